"""A folder of the user's meshes as a category: layouts, the NOCS frame, appearance, bad files, pose ranges, the CLI."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from navpose_core.commands.data import main
from navpose_core.data import synth as synth_mod
from navpose_core.data.format import COMPLETE, read_dataset
from navpose_core.data.meshes import (DEFAULT_COLOUR, MeshFrame, face_colour_atlas, find_mesh_files, load_parts,
                                      scan_meshes)
from navpose_core.data.pose_ranges import PoseRanges, prior_from_meta, read_pose_ranges
from navpose_core.data.render import PyBulletRenderer
from navpose_core.data.synth import SynthConfig, synthesize
from navpose_core.data.synth_camera import Intrinsics
from navpose_core.errors import DatasetError, InvalidInputError

Z_UP = MeshFrame.from_axes("+z", "+x")
GOOD = ["box_a.obj", "box_b.ply", "can.stl", "mug1/models/model_normalized.obj", "textured.glb"]
BAD = {"broken.obj": "trimesh cannot read it", "empty.ply": "trimesh cannot read it",
       "nan.obj": "non-finite", "point.obj": "one point", "points.ply": "no triangles (only PointCloud)"}


# ------------------------------------------------------------------------------------------------ frame
def test_up_and_front_make_the_rotation_into_the_nocs_frame() -> None:
    m = MeshFrame.from_axes("+z", "-y").matrix()
    np.testing.assert_allclose(m @ [0, 0, 1], [0, 1, 0], atol=1e-12)  # up -> +y
    np.testing.assert_allclose(m @ [0, -1, 0], [1, 0, 0], atol=1e-12)  # front -> +x
    assert np.linalg.det(m) == pytest.approx(1.0)
    np.testing.assert_allclose(MeshFrame.from_axes().matrix(), np.eye(3))
    same = MeshFrame.from_values([float(v) for v in m.reshape(-1)])
    assert same == MeshFrame.from_axes("+z", "-y")


@pytest.mark.parametrize(("call", "message"), [
    (lambda: MeshFrame.from_axes("+z", "-z"), "parallel"),
    (lambda: MeshFrame.from_axes("up", "+x"), "is not an axis"),
    (lambda: MeshFrame.from_values([2, 0, 0, 0, 1, 0, 0, 0, 1]), "must be a rotation"),
    (lambda: MeshFrame.from_values([-1, 0, 0, 0, 1, 0, 0, 0, 1]), "must be a rotation"),
    (lambda: MeshFrame.from_values([1, 0, 0]), "needs 9 numbers"),
])
def test_bad_frames_are_one_line_errors(call, message) -> None:
    with pytest.raises(InvalidInputError, match=message):
        call()


def test_a_mesh_is_rotated_then_normalised_to_unit_diagonal(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(2.0, 4.0, 6.0))
    box.apply_translation([10.0, -3.0, 5.0])
    box.export(tmp_path / "box.obj")
    parts, appearance, diag, centre = load_parts(tmp_path / "box.obj", MeshFrame(), DEFAULT_COLOUR)
    v = np.concatenate([p.vertices for p in parts])
    assert diag == pytest.approx(math.sqrt(4 + 16 + 36)) and appearance == "default colour"
    np.testing.assert_allclose(centre, [10.0, -3.0, 5.0], atol=1e-9)
    np.testing.assert_allclose((v.min(0) + v.max(0)) / 2, 0.0, atol=1e-12)
    assert np.linalg.norm(v.max(0) - v.min(0)) == pytest.approx(1.0)
    np.testing.assert_allclose(v.max(0) - v.min(0), np.array([2.0, 4.0, 6.0]) / diag, atol=1e-12)
    parts, _, _, _ = load_parts(tmp_path / "box.obj", Z_UP, DEFAULT_COLOUR)  # file z (6) becomes the height (y)
    v = np.concatenate([p.vertices for p in parts])
    np.testing.assert_allclose(v.max(0) - v.min(0), np.array([2.0, 6.0, 4.0]) / diag, atol=1e-12)


# ---------------------------------------------------------------------------------- layouts, bad files
def test_layouts_one_file_per_object_shapenet_and_nocs(tmp_path: Path) -> None:
    tri = trimesh.creation.box()
    for rel in ("a.obj", "shapenet/1a2b/models/model_normalized.obj", "obj_models/train/03797390/x1/model.obj",
                "obj_models/real_test/mug_red.obj", ".hidden/skip.obj", "notes/readme.txt"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        if rel.endswith(".obj"):
            tri.export(tmp_path / rel)
        else:
            (tmp_path / rel).write_text("x")
    found = [p.relative_to(tmp_path).as_posix() for p in find_mesh_files(tmp_path)]
    assert found == ["a.obj", "obj_models/real_test/mug_red.obj", "obj_models/train/03797390/x1/model.obj",
                     "shapenet/1a2b/models/model_normalized.obj"]


def test_bad_meshes_are_skipped_with_one_reason_each(tiny_meshes: Path) -> None:
    source = scan_meshes(tiny_meshes, Z_UP)
    assert [f.file for f in source.files] == GOOD
    assert [f for f, _ in source.skipped] == sorted(BAD)
    for file, reason in source.skipped:
        assert BAD[file] in reason and "\n" not in reason
    kinds = {f.file: f.appearance for f in source.files}
    assert kinds["textured.glb"] == "texture" and kinds["box_b.ply"] == "vertex colours"
    assert kinds["box_a.obj"] == "default colour"
    assert len({f.sha256 for f in source.files}) == len(GOOD)


def test_a_folder_without_usable_meshes_is_refused(tmp_path: Path, tiny_meshes: Path) -> None:
    with pytest.raises(InvalidInputError, match="is not a folder"):
        scan_meshes(tmp_path / "missing")
    (tmp_path / "none").mkdir()
    with pytest.raises(InvalidInputError, match="holds no mesh file"):
        scan_meshes(tmp_path / "none")
    (tmp_path / "bad").mkdir()
    shutil.copy(tiny_meshes / "nan.obj", tmp_path / "bad" / "nan.obj")
    with pytest.raises(InvalidInputError, match=r"none of the 1 mesh files .* is usable \(first: nan.obj: "):
        scan_meshes(tmp_path / "bad")


# ------------------------------------------------------------------------------------------- appearance
def _view(source, index: int, azimuth: float, elevation: float) -> np.ndarray:
    with PyBulletRenderer(Intrinsics.chen(64), 1.25, supersample=1) as renderer:
        renderer.load(source.instance("x", index))
        rgb, _ = renderer.render_centred(math.radians(azimuth), math.radians(elevation))
    return rgb.astype(int)


def test_textures_vertex_colours_and_the_default_colour_are_rendered(tiny_meshes: Path) -> None:
    source = scan_meshes(tiny_meshes, Z_UP, colour=(0.9, 0.1, 0.1, 1.0))
    index = {f.file: i for i, f in enumerate(source.files)}
    front = _view(source, index["textured.glb"], 0.0, 0.0)  # the +x face: upper half yellow, lower half blue
    top, bottom = front[22, 32], front[42, 32]
    assert top[0] > 150 and top[1] > 100 and top[2] < 60, top
    assert bottom[2] > 150 and bottom[0] < 60, bottom
    above = _view(source, index["box_b.ply"], 0.0, 90.0)  # the top face's vertices are all red
    assert above[32, 32, 0] > 120 and above[32, 32, 2] < 60, above[32, 32]
    plain = _view(source, index["box_a.obj"], 30.0, 20.0)  # no colours in the file: --colour
    assert plain[32, 32, 0] > 120 and plain[32, 32, 1] < 60 and plain[32, 32, 2] < 60, plain[32, 32]


def test_an_obj_with_mtl_and_image_keeps_its_texture(tmp_path: Path, tiny_meshes: Path) -> None:
    mesh = trimesh.load(tiny_meshes / "textured.glb", force="mesh")
    mesh.export(tmp_path / "tex.obj")  # trimesh writes tex.obj, material.mtl and the texture image beside it
    parts, appearance, _, _ = load_parts(tmp_path / "tex.obj", MeshFrame(), DEFAULT_COLOUR)
    assert appearance == "texture" and parts[0].texture is not None and parts[0].uv is not None
    for image in tmp_path.glob("*.png"):
        image.unlink()
    assert load_parts(tmp_path / "tex.obj", MeshFrame(), DEFAULT_COLOUR)[1] == "material colour"


def test_a_part_over_pybullets_vertex_limit_is_split_into_bodies(tiny_meshes: Path, monkeypatch) -> None:
    from navpose_core.data import render as render_mod

    source = scan_meshes(tiny_meshes, Z_UP)
    index = [f.file for f in source.files].index("mug1/models/model_normalized.obj")  # 208 faces, vertex colours
    whole = _view(source, index, 40.0, 30.0)
    monkeypatch.setattr(render_mod, "MAX_VERTICES", 300)  # 50 double-sided flat faces per body
    with PyBulletRenderer(Intrinsics.chen(64), 1.25, supersample=1) as renderer:
        renderer.load(source.instance("x", index))
        assert len(renderer._bodies) == 5
        split, _ = renderer.render_centred(math.radians(40.0), math.radians(30.0))
    np.testing.assert_array_equal(split.astype(int), whole)


def test_face_colour_atlas_gives_each_face_its_texel() -> None:
    colours = np.random.default_rng(0).random((7, 3))
    uv, texture = face_colour_atlas(colours)
    assert texture.shape == (3, 3, 3) and uv.shape == (21, 2)
    h, w = texture.shape[:2]
    for k in range(7):
        u, v = uv[3 * k]
        row, col = int((1.0 - v) * h), int(u * w)
        np.testing.assert_array_equal(texture[row, col], np.rint(colours[k] * 255).astype(np.uint8))


# ------------------------------------------------------------------------------------------ pose ranges
def test_pose_ranges_from_yaml_options_and_their_prior(tmp_path: Path) -> None:
    path = tmp_path / "ranges.yaml"
    path.write_text("elevation: [10, 60]\ninplane: [-20, 20]\nscale: [1.0, 1.1]\n")
    ranges = read_pose_ranges(path).updated(azimuth=(-45.0, 45.0), shift=None)
    assert ranges == PoseRanges(azimuth=(-45, 45), elevation=(10, 60), inplane=(-20, 20), scale=(1.0, 1.1))
    prior = ranges.prior(symmetric=False)
    np.testing.assert_allclose(prior.limits.low(), [-math.pi / 4, math.radians(10), math.radians(-20), -0.2, -0.2, 1.0])
    np.testing.assert_allclose(prior.initial, [0.0, math.radians(35), 0.0, 0.0, 0.0, 1.0])
    sym = ranges.prior(symmetric=True)
    assert sym.symmetric and sym.periodic_azimuth and sym.limits.azimuth == (-math.pi, math.pi)
    assert prior_from_meta({"pose_ranges": ranges.to_dict(), "symmetric": False}) == prior
    assert prior_from_meta({"category": "mug"}) is None


@pytest.mark.parametrize(("text", "message"), [
    ("elevation: [60, 10]\n", "impossible"),
    ("tilt: [0, 1]\n", "unknown key"),
    ("scale: [0, 1]\n", "must be > 0"),
    ("elevation: 30\n", "pair"),
    ("elevation: [0, 30\n", "not valid YAML"),
])
def test_bad_pose_range_files(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "r.yaml").write_text(text)
    with pytest.raises(InvalidInputError, match=message):
        read_pose_ranges(tmp_path / "r.yaml")


# --------------------------------------------------------------------------- synthesis, resume, the CLI
def test_cli_synth_meshes_writes_the_format_with_ranges_and_skips(tmp_path: Path, tiny_meshes: Path, capsys) -> None:
    (tmp_path / "r.yaml").write_text("elevation: [10, 40]\ninplane: [-10, 10]\n")
    out = tmp_path / "ds"
    argv = ["synth", "--meshes", str(tiny_meshes), "--category", "thing", "--up", "+z", "--views", "3", "--size", "32",
            "--purpose", "navigation", "--pose-ranges", str(tmp_path / "r.yaml"), "--scale", "1.0,1.1",
            "--symmetric", "--split", "0.6,0.2,0.2", "--out", str(out), "--quiet", "--supersample", "1"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert f"wrote 15 images of 5 thing instances to {out} (5 mesh files skipped)" in captured.out
    assert sorted(line.split(":")[0] for line in captured.err.splitlines() if line.startswith("skipped ")) == \
        [f"skipped {f}" for f in sorted(BAD)]
    assert "meshes: 5 usable (2 default colour, 1 texture, 2 vertex colours), 5 skipped" in captured.err
    meta, records = read_dataset(out)
    assert meta["category"] == "thing" and meta["symmetric"] is True and meta["source"] == "meshes"
    assert meta["pose_ranges"]["elevation"] == [10.0, 40.0] and meta["pose_ranges"]["scale"] == [1.0, 1.1]
    assert meta["pose_ranges"]["inplane"] == [-10.0, 10.0] and meta["pose_ranges"]["azimuth"] == [-90.0, 90.0]
    assert [m["file"] for m in meta["meshes"]] == GOOD and len(meta["skipped"]) == 5
    assert sorted(sum(meta["splits"].values(), [])) == list(range(5))
    states = np.array([r.state for r in records])
    assert (np.degrees(states[:, 1]) >= 10 - 1e-9).all() and (np.degrees(states[:, 1]) <= 40 + 1e-9).all()
    assert (np.abs(np.degrees(states[:, 2])) <= 10 + 1e-9).all() and (states[:, 5] >= 1.0).all()
    # the same command again: complete, nothing rewritten; another frame: refused (the meta differs)
    assert main(argv) == 0
    assert main([*argv[:6], "+y", *argv[7:]]) == 2
    assert "already holds another dataset (meta differs in: frame)" in capsys.readouterr().err
    # --instances N: the first N usable meshes
    assert main([*argv[:-5], "--instances", "2", "--split", "1,0,0", "--out", str(tmp_path / "two"), "--quiet"]) == 0
    assert [m["file"] for m in json.loads((tmp_path / "two" / "meta.json").read_text())["meshes"]] == GOOD[:2]


def test_resume_after_an_interrupt_and_a_changed_mesh(tmp_path: Path, mesh_writer, monkeypatch) -> None:
    meshes = mesh_writer(tmp_path / "meshes", bad=False)

    def config(out: Path) -> SynthConfig:
        source = scan_meshes(meshes, Z_UP)
        return SynthConfig(category="thing", out=out, instances=len(source.files), views=2, size=32, supersample=1,
                           split=(0.6, 0.2, 0.2), meshes=source)

    whole = synthesize(config(tmp_path / "whole"), progress=False)
    real = synth_mod.render_instance
    calls = {"n": 0}

    def flaky(cfg, renderer, writer, instance):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(cfg, renderer, writer, instance)

    monkeypatch.setattr(synth_mod, "render_instance", flaky)
    with pytest.raises(KeyboardInterrupt):
        synthesize(config(tmp_path / "part"), progress=False)
    assert not (tmp_path / "part" / COMPLETE).exists()
    monkeypatch.setattr(synth_mod, "render_instance", real)
    synthesize(config(tmp_path / "part"), progress=False)
    files = sorted(p.relative_to(whole).as_posix() for p in whole.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "part").as_posix() for p in (tmp_path / "part").rglob("*")
                           if p.is_file())
    for rel in files:
        assert (whole / rel).read_bytes() == (tmp_path / "part" / rel).read_bytes(), rel
    # a mesh edited after the scan is not rendered silently; a rescan is another dataset
    stale = config(tmp_path / "stale")
    trimesh.creation.box(extents=(1.0, 1.0, 2.0)).export(meshes / "box_a.obj")
    with pytest.raises(InvalidInputError, match="box_a.obj changed since the dataset was started"):
        synthesize(stale, progress=False)
    with pytest.raises(DatasetError, match=r"meta differs in: meshes"):
        synthesize(config(whole), progress=False)


def test_cli_mesh_errors_are_one_line(tmp_path: Path, tiny_meshes: Path, capsys) -> None:
    base = ["synth", "--category", "thing", "--out", str(tmp_path / "x"), "--quiet"]
    cases = [
        (["--up", "+z"], "--up only apply with --meshes"),
        (["--meshes", str(tiny_meshes), "--up", "+z", "--align", "1,0,0,0,1,0,0,0,1"], "either --align or --up"),
        (["--meshes", str(tmp_path / "nope")], "is not a folder"),
        (["--meshes", str(tiny_meshes), "--colour", "2,0,0"], "must be three values in [0, 1]"),
        (["--meshes", str(tiny_meshes), "--elevation", "50,10"], "impossible"),
        (["--meshes", str(tiny_meshes), "--instances", "0"], "must be >= 1"),
    ]
    for extra, message in cases:
        assert main([*base, *extra]) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("error: ") and message in err[-1], (extra, err)
    assert main(["synth", "--meshes", str(tiny_meshes), "--category", "my cat", "--out", str(tmp_path / "y")]) == 2
    assert "category name 'my cat'" in capsys.readouterr().err


def test_cli_grid_of_the_meshes(tmp_path: Path, tiny_meshes: Path, capsys) -> None:
    from navpose_core.io import read_image

    assert main(["grid", "--meshes", str(tiny_meshes), "--up", "+z", "--size", "32", "--out", str(tmp_path / "g.png")]) == 0
    image = read_image(tmp_path / "g.png", "rgb")
    assert image.shape == (5 * 34, 3 * 32 + 4 * 34, 3)
    assert (image[:, 3 * 32:] < 200).any()  # the renders are not blank
    assert main(["grid", "--meshes", str(tiny_meshes), "--size", "32", "--instances", "2", "--out", str(tmp_path / "h.png")]) == 0
    assert read_image(tmp_path / "h.png", "rgb").shape[0] == 2 * 34
