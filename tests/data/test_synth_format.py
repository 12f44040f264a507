"""Synthesis pipeline, the dataset format, the Chen hdf5 layout, the CLI and the DataModule."""

from __future__ import annotations

import errno
import hashlib
import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from navpose_core.data import synth as synth_mod
from navpose_core.data.chen_hdf5 import read_chen_hdf5
from navpose_core.commands.data import main
from navpose_core.data.datamodule import NavposeDataModule, NavposeDataset
from navpose_core.data.format import COMPLETE, read_dataset, split_ids
from navpose_core.data.synth import SynthConfig, synthesize
from navpose_core.errors import DatasetError, InvalidInputError
from navpose_core.geometry import state_rotation_matrix
from navpose_core import io as navpose_io
from navpose_core.io import read_image


def _config(out: Path, **kw) -> SynthConfig:
    base = dict(category="mug", out=out, instances=5, views=3, size=32, seed=0, purpose="navigation", supersample=1)
    base.update(kw)
    return SynthConfig(**base)


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return synthesize(_config(tmp_path_factory.mktemp("ds") / "mug"), progress=False)


def test_dataset_records_are_consistent(dataset: Path) -> None:
    meta, records = read_dataset(dataset)
    assert (dataset / COMPLETE).exists() and len(records) == 15
    assert meta["intrinsics"] == [[35.0, 0.0, 15.5], [0.0, 35.0, 15.5], [0.0, 0.0, 1.0]]
    for r in records:
        state = torch.tensor([r.state], dtype=torch.float64)
        np.testing.assert_allclose(r.R, state_rotation_matrix(state[:, :3])[0].numpy(), atol=1e-12)
        assert r.t[2] == pytest.approx(meta["distance"] * r.state[5])
        mask = read_image(dataset / r.mask)
        img = read_image(dataset / r.image)
        assert mask.shape == (32, 32) and set(np.unique(mask)) <= {0, 255} and (mask > 0).sum() > 10
        assert img.shape == (32, 32, 3)
        assert (img[mask == 0] > 200).all(axis=-1).mean() > 0.95  # white background around the object
    names = ("azimuth", "elevation", "inplane", "tx", "ty", "scale")
    lo, hi = zip(*(meta["pose_range"][n] for n in names))
    states = np.array([r.state for r in records])
    assert (states >= np.array(lo) - 1e-12).all() and (states <= np.array(hi) + 1e-12).all()


def test_split_is_by_instance(dataset: Path) -> None:
    meta, _ = read_dataset(dataset)
    train, val, test = (NavposeDataset(dataset, s) for s in ("train", "val", "test"))
    assert set(train.instances).isdisjoint(test.instances) and set(train.instances).isdisjoint(val.instances)
    assert sorted(train.instances + val.instances + test.instances) == list(range(5))
    assert len(train) == 3 * len(train.instances)
    s = split_ids(200, (0.8, 0.1, 0.1), 0)
    assert [len(s[k]) for k in ("train", "val", "test")] == [160, 20, 20]
    assert split_ids(200, (0.8, 0.1, 0.1), 1) != s
    with pytest.raises(InvalidInputError, match="summing to 1"):
        split_ids(10, (0.8, 0.1, 0.2), 0)


def test_datamodule_items(dataset: Path) -> None:
    dm = NavposeDataModule(dataset, batch_size=4)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape == (4, 3, 32, 32) and batch["image"].dtype == torch.float32
    assert -1.0 <= float(batch["image"].min()) and float(batch["image"].max()) <= 1.0
    assert batch["mask"].shape == (4, 1, 32, 32) and set(batch["mask"].unique().tolist()) <= {0.0, 1.0}
    assert batch["state"].shape == (4, 6) and batch["R"].shape == (4, 3, 3) and batch["t"].shape == (4, 3)
    assert batch["category"] == ["mug"] * 4
    test_ids = set(dm.datasets["test"].instances)
    assert not test_ids & set(batch["instance"].tolist())


def test_same_seed_same_bytes_and_resume_after_interrupt(tmp_path: Path, dataset: Path, monkeypatch) -> None:
    again = synthesize(_config(tmp_path / "again"), progress=False)
    assert _digest(again) == _digest(dataset)
    other = synthesize(_config(tmp_path / "seed1", seed=1), progress=False)
    assert _digest(other)["records.jsonl"] != _digest(dataset)["records.jsonl"]

    real = synth_mod.render_instance
    calls = {"n": 0}

    def flaky(config, renderer, writer, instance):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(config, renderer, writer, instance)

    monkeypatch.setattr(synth_mod, "render_instance", flaky)
    with pytest.raises(KeyboardInterrupt):
        synthesize(_config(tmp_path / "partial"), progress=False)
    assert not (tmp_path / "partial" / COMPLETE).exists()
    with pytest.raises(DatasetError, match="unfinished"):
        read_dataset(tmp_path / "partial")
    monkeypatch.setattr(synth_mod, "render_instance", real)
    synthesize(_config(tmp_path / "partial"), progress=False)  # resumes
    assert _digest(tmp_path / "partial") == _digest(dataset)


def test_refuses_folder_holding_another_dataset(tmp_path: Path, dataset: Path) -> None:
    with pytest.raises(DatasetError, match=r"already holds another dataset \(meta differs in: views\)"):
        synthesize(_config(dataset, views=4), progress=False)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("hello")
    with pytest.raises(DatasetError, match="not empty and holds no navpose dataset"):
        synthesize(_config(tmp_path / "junk"), progress=False)


def test_write_errors_surface_and_leave_no_complete_marker(tmp_path: Path, monkeypatch) -> None:
    real_replace = os.replace

    def full_disk(src, dst):
        if str(dst).endswith("00002_00001.png"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(navpose_io.os, "replace", full_disk)
    with pytest.raises(DatasetError, match="No space left on device.*free disk space"):
        synthesize(_config(tmp_path / "full"), progress=False)
    assert not (tmp_path / "full" / COMPLETE).exists()
    assert not list((tmp_path / "full").rglob("*.tmp"))


def test_bad_config_values() -> None:
    with pytest.raises(InvalidInputError, match="valid categories: bottle, bowl"):
        SynthConfig(category="teapot", out=Path("x"))
    with pytest.raises(InvalidInputError, match="valid purposes"):
        SynthConfig(category="mug", out=Path("x"), purpose="fun")
    with pytest.raises(InvalidInputError, match="centred renders only"):
        SynthConfig(category="mug", out=Path("x"), purpose="navigation", output_format="chen-hdf5")


def test_cli_synth_info_convert_roundtrip(tmp_path: Path, capsys) -> None:
    out = tmp_path / "bowl"
    assert main(["synth", "--category", "bowl", "--instances", "3", "--views", "2", "--size", "32", "--out", str(out),
                 "--format", "chen-hdf5", "--quiet", "--supersample", "1"]) == 0
    meta, records = read_dataset(out)
    assert all(r.state[2:] == [0.0, 0.0, 0.0, 1.0] for r in records)  # generator sets are centred
    with h5py.File(out / "bowl.hdf5") as f:
        raw = f["images"][()]
        poses = f["poses"][()]
    assert raw.shape == (6, 32, 32, 3) and poses.shape == (6, 2)
    first = read_image(out / records[0].image)
    np.testing.assert_array_equal(raw[0], first[..., ::-1])  # stored BGR as Chen's files
    assert ((poses[:, 1] >= 0) & (poses[:, 1] < 360)).all() and ((poses[:, 0] >= 0) & (poses[:, 0] <= 90)).all()

    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["images"] == 6 and info["category"] == "bowl"

    back = tmp_path / "back"
    assert main(["convert", "--to", "navpose", str(out / "bowl.hdf5"), str(back), "--category", "bowl",
                 "--views-per-model", "2"]) == 0
    meta2, records2 = read_dataset(back)
    for a, b in zip(records, records2):
        np.testing.assert_allclose(a.state, b.state, atol=1e-9)
        np.testing.assert_allclose(a.R, b.R, atol=1e-9)
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)
        np.testing.assert_array_equal(read_image(out / a.image), read_image(back / b.image))
        assert (read_image(back / b.mask) > 0).sum() > 0
    rgb, _ = read_chen_hdf5(out / "bowl.hdf5")
    np.testing.assert_array_equal(rgb[0], first)
    assert main(["convert", "--to", "chen-hdf5", str(back), str(tmp_path / "again.hdf5"), "--channel-order", "rgb"]) == 0
    rgb2, poses2 = read_chen_hdf5(tmp_path / "again.hdf5", channel_order="rgb")
    np.testing.assert_array_equal(rgb2, rgb)
    np.testing.assert_allclose(poses2, poses, atol=1e-9)


def test_cli_errors_are_one_line(tmp_path: Path, capsys) -> None:
    assert main(["synth", "--category", "teapot", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown category 'teapot'; valid categories: bottle, bowl, camera, can, laptop, mug, car")
    assert main(["info", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_transparent_background(tmp_path: Path) -> None:
    root = synthesize(_config(tmp_path / "t", instances=3, views=1, background="transparent"), progress=False)
    _, records = read_dataset(root)
    img = read_image(root / records[0].image)
    mask = read_image(root / records[0].mask)
    assert img.shape == (32, 32, 4)
    assert (img[..., 3][mask == 0] < 128).all() and (img[..., 3][mask > 0] >= 128).all()
    item = NavposeDataset(root, "train")[0]
    assert item["image"].shape == (3, 32, 32)
