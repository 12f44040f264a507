"""Synthesis of a posed category dataset: procedural instances (or the user's meshes) x sampled views -> the navpose format.

With ``SynthConfig.meshes`` (``navpose data synth --meshes DIR``) instance i is the i-th usable mesh of the folder
(:mod:`navpose_core.data.meshes`), the category's facts are the user's pose ranges and symmetry
(:mod:`navpose_core.data.pose_ranges`), and ``meta.json`` also records the meshes (with their sha256), the
skipped files with their reasons, the frame and the ranges; everything else below holds as for a procedural one.

Convention: instance i of category c under seed k is drawn from
``SeedSequence([k, crc32(c), i])`` (its first child seeds the shape, its second the views and
lights), so an instance does not depend on how many others are made, and the same seed gives
bitwise the same files. Views are sampled uniformly in the category's pose range for the purpose
(:mod:`navpose_core.data.categories`); the record's state, R and t follow
:mod:`navpose_core.data.synth_camera`. Splits are by instance, from a permutation under the seed.

Workers: ``synthesize(config, workers=N)`` renders whole instances in N spawned processes, each with
its own pybullet client; a worker writes its instance's images and, last, its ``parts/`` file, exactly
as one process does, and the parent joins the parts in instance order. Since an instance's files depend
only on the config and the instance id, any number of workers writes bitwise the same dataset, and a
run interrupted under one worker count resumes under any other. The worker count is not part of the
dataset's meta.
"""

from __future__ import annotations

import multiprocessing
import signal
import zlib
from concurrent.futures import FIRST_EXCEPTION, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from navpose_core.data.synth_camera import Intrinsics, synth_state_to_camera_pose
from navpose_core.data.categories import CategorySpec, category_spec, check_purpose
from navpose_core.data.chen_hdf5 import navpose_to_chen
from navpose_core.data.format import SPLITS, DatasetWriter, Record, check_split, read_dataset, split_ids
from navpose_core.data.meshes import MeshSource, check_category_name
from navpose_core.data.render import Lighting, PyBulletRenderer, warp_view
from navpose_core.data.shapes import make_instance
from navpose_core.errors import DatasetError, InvalidInputError

BACKGROUNDS: tuple[str, ...] = ("white", "transparent")
OUTPUT_FORMATS: tuple[str, ...] = ("navpose", "chen-hdf5")
# v2: the renderer's principal point at the image centre (v1 drew everything +0.5 raster px right and 0.5 px up);
# a v1 dataset is not resumed into (its meta differs)
GENERATOR_NAME = ("navpose_core.data.synth v2 (procedural trimesh instances, pybullet TinyRenderer, "
                  "principal point at the centre)")
MESH_GENERATOR_NAME = ("navpose_core.data.synth v2 (user meshes loaded by trimesh, pybullet TinyRenderer, "
                       "principal point at the centre)")


@dataclass(frozen=True)
class SynthConfig:
    """What to synthesize. Convention: ``split`` = (train, val, test) fractions of the instances;
    ``lighting`` in [0, 1] scales the random light variation; ``supersample`` >= 1 anti-aliasing factor;
    ``meshes`` set: the category is the user's (:mod:`navpose_core.data.meshes`), instance i is its i-th usable
    file and ``instances`` must equal their number."""

    category: str
    out: Path
    instances: int = 200
    views: int = 100
    size: int = 64
    seed: int = 0
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    purpose: str = "generator"
    background: str = "white"
    supersample: int = 2
    lighting: float = 1.0
    output_format: str = "navpose"
    channel_order: str = "bgr"
    extra: dict[str, Any] = field(default_factory=dict)
    meshes: MeshSource | None = None

    def __post_init__(self) -> None:
        if self.meshes is None:
            category_spec(self.category)
        else:
            check_category_name(self.category)
            if self.instances != len(self.meshes.files):
                raise InvalidInputError(f"{self.instances} instances asked for but {len(self.meshes.files)} usable "
                                        "meshes found; a mesh dataset has one instance per usable mesh")
        check_purpose(self.purpose)
        if self.instances < 1 or self.views < 1:
            raise InvalidInputError(f"--instances ({self.instances}) and --views ({self.views}) must be >= 1")
        if self.size < 8 or self.size > 1024:
            raise InvalidInputError(f"--size {self.size} must lie in [8, 1024] pixels")
        if self.background not in BACKGROUNDS:
            raise InvalidInputError(f"unknown background {self.background!r}; valid: {', '.join(BACKGROUNDS)}")
        if self.output_format not in OUTPUT_FORMATS:
            raise InvalidInputError(f"unknown format {self.output_format!r}; valid: {', '.join(OUTPUT_FORMATS)}")
        if self.output_format == "chen-hdf5" and self.purpose != "generator":
            raise InvalidInputError("--format chen-hdf5 holds centred renders only: use it with --purpose generator")
        if not 0.0 <= self.lighting <= 1.0:
            raise InvalidInputError(f"lighting strength {self.lighting} must lie in [0, 1]")
        if self.supersample < 1 or self.supersample > 8:
            raise InvalidInputError(f"supersample {self.supersample} must lie in [1, 8]")
        check_split(self.split)

    @property
    def spec(self) -> CategorySpec:
        """The category's facts: the procedural table's entry, or the user's ranges and symmetry for meshes."""
        if self.meshes is None:
            return category_spec(self.category)
        return self.meshes.ranges.spec(self.category, self.meshes.symmetric)


def instance_seed(seed: int, category: str, instance: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(seed), zlib.crc32(category.encode()), int(instance)])


def sample_views(config: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """(views, 6) states uniform in the category's range for the purpose (radians, normalised units)."""
    rng_ = config.spec.pose_range(config.purpose)
    low, high = np.array(rng_.low()), np.array(rng_.high())
    poses = low + (high - low) * rng.uniform(size=(config.views, 6))
    if config.purpose == "generator":
        poses[:, 2:5] = 0.0
        poses[:, 5] = 1.0
    return poses


def build_meta(config: SynthConfig) -> dict[str, Any]:
    spec = config.spec
    pr = spec.pose_range(config.purpose)
    intr = Intrinsics.chen(config.size)
    return {
        "category": config.category, "image_size": config.size, "intrinsics": intr.matrix(),
        "background": config.background, "pose_convention": "navpose-v1", "unit": "bbox_diagonal",
        "distance": spec.distance, "symmetric": spec.symmetric, "purpose": config.purpose,
        "instances": config.instances, "views": config.views, "seed": config.seed,
        "splits": split_ids(config.instances, config.split, config.seed),
        "pose_range": {n: [float(pr.low()[k]), float(pr.high()[k])] for k, n in
                       enumerate(("azimuth", "elevation", "inplane", "tx", "ty", "scale"))},
        "lighting": config.lighting, "supersample": config.supersample,
        "output_format": config.output_format,
        "channel_order": config.channel_order if config.output_format == "chen-hdf5" else None,
        "generator": GENERATOR_NAME if config.meshes is None else MESH_GENERATOR_NAME,
        **(config.meshes.meta() if config.meshes is not None else {}), **config.extra,
    }


def render_instance(config: SynthConfig, renderer: PyBulletRenderer, writer: DatasetWriter, instance: int) -> list[Record]:
    """Render and write all views of one instance; returns its records."""
    shape_ss, view_ss = instance_seed(config.seed, config.category, instance).spawn(2)
    if config.meshes is None:
        renderer.load(make_instance(config.category, shape_ss))
    else:
        renderer.load(config.meshes.instance(config.category, instance))
    rng = np.random.default_rng(view_ss)
    poses = sample_views(config, rng)
    rot, t = synth_state_to_camera_pose(torch.from_numpy(poses), renderer.intrinsics, renderer.distance)
    records = []
    for v in range(config.views):
        light = Lighting.sample(rng, config.lighting)
        rgb, alpha = renderer.render_centred(float(poses[v, 0]), float(poses[v, 1]), light)
        rgb, alpha = warp_view(rgb, alpha, poses[v])
        mask = np.where(alpha >= 0.5, 255, 0).astype(np.uint8)
        image = rgb
        if config.background == "transparent":
            image = np.concatenate([rgb, np.clip(np.rint(alpha * 255), 0, 255).astype(np.uint8)[..., None]], axis=-1)
        img_path, mask_path = writer.write_view(instance, v, image, mask)
        records.append(Record(img_path, mask_path, instance, v, poses[v].tolist(), rot[v].tolist(), t[v].tolist()))
    return records


def synthesize(config: SynthConfig, progress: bool = True, workers: int = 1) -> Path:
    """Write (or resume) the dataset of ``config`` into ``config.out`` with ``workers`` processes; returns the folder.

    The files do not depend on ``workers`` (see the module docstring).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidInputError(f"--workers {workers!r} must be an integer >= 1 (the number of render processes), "
                                "e.g. --workers 2")
    out = Path(config.out)
    writer = DatasetWriter(out, build_meta(config))
    if writer.complete:
        return out
    _remove_stale_temporaries(out)
    done = writer.finished_instances()
    todo = [i for i in range(config.instances) if i not in done]
    bar = tqdm(total=config.instances * config.views, initial=len(done) * config.views, unit="img",
               desc=f"synth {config.category}", disable=not progress)
    try:
        if workers == 1 or len(todo) <= 1:
            with PyBulletRenderer(Intrinsics.chen(config.size), config.spec.distance, config.supersample) as renderer:
                for i in todo:
                    writer.finish_instance(i, render_instance(config, renderer, writer, i))
                    bar.update(config.views)
        else:
            _render_in_workers(config, todo, min(workers, len(todo)), lambda: bar.update(config.views))
    finally:
        bar.close()
    hook = None
    if config.output_format == "chen-hdf5":
        def hook() -> None:
            export_chen(out, config)
    writer.finalise(list(range(config.instances)), before_complete=hook)
    return out


def _remove_stale_temporaries(root: Path) -> None:
    """Delete the temporary files a killed run left (``navpose_core.io.atomic_path``'s ``.<name>.<random>.tmp``),
    so that a resumed dataset holds exactly the files of an uninterrupted one."""
    for folder in (root, root / "images", root / "masks", root / "parts"):
        for path in folder.glob(".*.tmp"):
            path.unlink(missing_ok=True)


def _ignore_interrupts() -> None:
    """Worker initialiser: Ctrl-C is the parent's to handle (it cancels the pending instances)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)


def _render_task(config: SynthConfig, instance: int) -> int:
    """One worker task: render, write and finish ``instance`` in a private renderer; returns its id."""
    writer = DatasetWriter(Path(config.out), build_meta(config))
    with PyBulletRenderer(Intrinsics.chen(config.size), config.spec.distance, config.supersample) as renderer:
        writer.finish_instance(instance, render_instance(config, renderer, writer, instance))
    return instance


def _render_in_workers(config: SynthConfig, todo: list[int], workers: int, on_done: Callable[[], None]) -> None:
    """Render the ``todo`` instances in ``workers`` spawned processes; the first failure cancels the rest."""
    context = multiprocessing.get_context("spawn")  # no forked pybullet or torch state; the same on every OS
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_ignore_interrupts)
    futures: list[Future[int]] = []
    try:
        futures = [pool.submit(_render_task, config, i) for i in todo]
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_EXCEPTION)
            for future in finished:
                future.result()  # re-raises a worker's error here
                on_done()
    except BrokenProcessPool as exc:
        raise DatasetError(f"a synthesis worker process died ({exc}); finished instances are kept: run the same "
                           "command again to resume (with fewer --workers if memory ran out)") from None
    finally:
        for future in futures:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def export_chen(root: Path, config: SynthConfig) -> Path:
    """Write ``<root>/<category>.hdf5`` in Chen et al.'s layout from the (joined) records."""
    return navpose_to_chen(root, root / f"{config.category}.hdf5", config.channel_order, require_complete=False)


def dataset_summary(root: Path) -> dict[str, Any]:
    """What ``navpose data info`` prints: meta facts and counts per split."""
    meta, records = read_dataset(root)
    per_split = {}
    for s in SPLITS:
        ids = set(meta["splits"].get(s, []))
        per_split[s] = {"instances": len(ids), "images": sum(r.instance in ids for r in records)}
    return {"root": str(root), "category": meta.get("category"), "purpose": meta.get("purpose"),
            "image_size": meta.get("image_size"), "background": meta.get("background"),
            "instances": meta.get("instances"), "views": meta.get("views"), "images": len(records),
            "splits": per_split, "intrinsics": meta.get("intrinsics"), "distance": meta.get("distance"),
            "pose_range": meta.get("pose_range"), "seed": meta.get("seed"), "generator": meta.get("generator"),
            "source": meta.get("source", "procedural"), "symmetric": meta.get("symmetric"),
            "skipped": len(meta.get("skipped", []))}
