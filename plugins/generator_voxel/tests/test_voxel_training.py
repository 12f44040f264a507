"""Training: pair datasets (navpose folder, Chen hdf5), a real optimisation step, resume and export."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from PIL import Image

from navpose_core.errors import DatasetError
from navpose_voxel.config import VoxelConfig
from navpose_voxel.data import ChenHDF5PairDataset, NavposePairDataset
from navpose_voxel.generator import VoxelGenerator
from navpose_voxel.train import VoxelTrainer, export_lightning, main

TINY = VoxelConfig(latent_dim=4, volume_size=8, const_channels=8, volume_channels=(8, 8), proj_channels=16,
                   decoder_channels=(8, 8), encoder_channels=(8, 8, 8, 8), encoder_hidden=16)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _write_navpose(root: Path, n_inst: int = 3, n_views: int = 4, size: int = 40) -> Path:
    (root / "images").mkdir(parents=True)
    rng = np.random.default_rng(0)
    records = []
    for inst in range(n_inst):
        for v in range(n_views):
            img = np.full((size, size, 3), 255, np.uint8)
            img[10:30, 12 + v:28 + v] = rng.integers(0, 255, 3)
            name = f"images/{inst}_{v}.png"
            Image.fromarray(img).save(root / name)
            records.append({"image": name, "instance": inst, "view": v,
                            "state": [0.3 * v, 0.2 * inst, 0.0, 0.0, 0.0, 1.0]})
    meta = {"format": "navpose-dataset", "version": 1, "category": "mug", "image_size": size,
            "background": "white", "splits": {"train": [0, 1], "val": [2], "test": []}}
    (root / "meta.json").write_text(json.dumps(meta))
    (root / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (root / "COMPLETE").touch()
    return root


def test_navpose_pairs_are_two_views_of_one_instance(tmp_path: Path) -> None:
    ds = NavposePairDataset(_write_navpose(tmp_path / "d"), "train", image_size=32)
    assert len(ds) == 8
    torch.manual_seed(0)
    for i in range(len(ds)):
        item = ds[i]
        assert item["A"].shape == (3, 32, 32) and item["A"].min() >= -1 and item["A"].max() <= 1
        j = [k for k in range(len(ds)) if torch.equal(ds.images[k], item["B"])][0]
        assert int(ds.instances[j]) == item["instance"] == int(ds.instances[i])
        torch.testing.assert_close(item["rotation_B"], ds.rotations[j])


def test_navpose_dataset_errors(tmp_path: Path) -> None:
    root = _write_navpose(tmp_path / "d")
    with pytest.raises(DatasetError, match="no instances for split 'test'"):
        NavposePairDataset(root, "test")
    (root / "COMPLETE").unlink()
    with pytest.raises(DatasetError, match="COMPLETE"):
        NavposePairDataset(root, "train")
    with pytest.raises(DatasetError, match="meta.json"):
        NavposePairDataset(tmp_path / "missing", "train")


def test_chen_hdf5_pairs(tmp_path: Path) -> None:
    path = tmp_path / "mug.hdf5"
    imgs = np.random.default_rng(0).integers(0, 255, (6, 64, 64, 4), dtype=np.uint8)
    imgs[..., 3] = 255
    imgs[0, :5, :5, 3] = 0  # transparent -> white
    poses = np.array([[10, 0], [20, 90], [30, 270], [40, 0], [50, 180], [60, 359]], dtype=np.float32)
    with h5py.File(path, "w") as f:
        f["images"] = imgs
        f["poses"] = poses
    ds = ChenHDF5PairDataset(path, n_views=3, image_size=32)
    assert len(ds) == 6 and sorted(ds.groups) == [0, 1]
    assert torch.all(ds.images[0, :, 0, 0] == 1.0)
    torch.testing.assert_close(ds.rotations[2, :2], torch.deg2rad(torch.tensor([-90.0, 30.0])))
    with pytest.raises(DatasetError, match="n_views"):
        ChenHDF5PairDataset(path, n_views=4)


def test_training_steps_reduce_the_loss_and_apply_kl(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = VoxelTrainer(TINY, "mug", lr=3e-3, lr_decay_start=1.0)
    ds = NavposePairDataset(_write_navpose(tmp_path / "d"), "train", image_size=32)
    batch = {k: torch.stack([ds[i][k] for i in range(8)]) if k != "instance" else None for k in ds[0]}
    opt = torch.optim.Adam(model.parameters(), lr=3e-3, betas=(0.5, 0.999))
    first = model.losses(batch)
    assert first["kl"] > 0
    torch.testing.assert_close(first["loss"], 10 * first["recon_l1"] + 0.01 * first["kl"])
    for _ in range(15):
        opt.zero_grad()
        out = model.losses(batch)
        out["loss"].backward()
        opt.step()
    assert model.losses(batch)["recon_l1"] < 0.8 * first["recon_l1"]


def test_cli_fit_resume_and_export(tmp_path: Path) -> None:
    data = _write_navpose(tmp_path / "d")
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(json.dumps({"model": {"config": TINY.to_dict()}}))
    common = ["--config", str(cfg), "--data.root", str(data), "--data.batch_size", "4",
              "--trainer.default_root_dir", str(tmp_path / "run"), "--trainer.enable_progress_bar", "false",
              "--trainer.logger", "false", "--trainer.enable_model_summary", "false"]
    export = tmp_path / "mug.pt"
    main(["fit", *common, "--trainer.max_steps", "2", "--model.export_path", str(export)])
    ckpts = sorted((tmp_path / "run").rglob("*.ckpt"))
    assert ckpts and not list((tmp_path / "run").rglob("*.tmp"))
    gen = VoxelGenerator(str(export))
    assert gen.config == TINY and gen.category == "mug" and gen.provenance["global_step"] == 2
    # resume: continues from step 2 to step 4
    main(["fit", *common, "--trainer.max_steps", "4", "--ckpt_path", str(ckpts[-1]),
          "--model.export_path", str(export)])
    assert VoxelGenerator(str(export)).provenance["global_step"] == 4
    out = export_lightning(str(sorted((tmp_path / "run").rglob("*.ckpt"))[-1]), str(tmp_path / "again.pt"))
    assert VoxelGenerator(str(out)).config == TINY
