"""SIGKILL the voxel generator's training in the middle, then resume from its last checkpoint."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

_spec = importlib.util.spec_from_file_location("_voxel_training", Path(__file__).with_name("test_voxel_training.py"))
_training = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_training)


def _cmd(tmp_path: Path, data: Path, cfg: Path, ckdir: Path, max_steps: int, export: Path) -> list[str]:
    args = ["fit", "--config", str(cfg), "--data.root", str(data), "--data.batch_size", "4",
            "--trainer.default_root_dir", str(tmp_path / "run"), "--trainer.enable_progress_bar", "false",
            "--trainer.logger", "false", "--trainer.enable_model_summary", "false",
            "--trainer.max_steps", str(max_steps), "--model.export_path", str(export),
            "--trainer.callbacks+=lightning.pytorch.callbacks.ModelCheckpoint",
            f"--trainer.callbacks.dirpath={ckdir}", "--trainer.callbacks.save_last=true",
            "--trainer.callbacks.every_n_train_steps=3", "--trainer.callbacks.save_top_k=-1"]
    return [sys.executable, "-c", "import sys; from navpose_voxel.train import main; main(sys.argv[1:])", *args]


@pytest.mark.slow
def test_sigkill_generator_training_then_resume(tmp_path):
    data = _training._write_navpose(tmp_path / "d")
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(json.dumps({"model": {"config": _training.TINY.to_dict()}}))
    ckdir = tmp_path / "ckpt"
    export = tmp_path / "mug.pt"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(_cmd(tmp_path, data, cfg, ckdir, 100000, export), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    last = ckdir / "last.ckpt"
    step = None
    try:
        deadline = time.time() + 180
        while time.time() < deadline and step is None:
            if proc.poll() is not None:
                pytest.fail(proc.stderr.read().decode()[-2000:])
            if last.is_file():
                try:
                    ck = torch.load(last, weights_only=True, map_location="cpu")
                    if ck["global_step"] >= 6:
                        step = ck["global_step"]
                except Exception:
                    pass
            time.sleep(0.2)
        assert step is not None, "no checkpoint appeared in time"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    ck = torch.load(last, weights_only=True, map_location="cpu")  # complete and loadable after the kill
    start = ck["global_step"]
    out = subprocess.run([*_cmd(tmp_path, data, cfg, tmp_path / "ckpt2", start + 3, export),
                          "--ckpt_path", str(last)], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    from navpose_voxel.generator import VoxelGenerator

    assert VoxelGenerator(str(export)).provenance["global_step"] == start + 3
