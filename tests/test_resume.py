"""Kill `navpose fit --policy dagger` with SIGKILL in the middle of a round, then resume from the last checkpoint."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

BASE = [sys.executable, "-m", "navpose_core", "fit",
        "--generator", "navpose_core.testing.TinyGenerator", "--generator.image_size", "16",
        "--generator.latent_dim", "2", "--policy", "dagger", "--policy.steps", "2",
        "--policy.samples_per_round", "64", "--policy.batch_size", "8", "--policy.hidden_dim", "16",
        "--data.num_val_targets", "0", "--trainer.enable_progress_bar", "false", "--trainer.logger", "false",
        "--trainer.limit_val_batches", "0"]


def _ckpt_args(dirpath: Path) -> list[str]:
    return ["--trainer.callbacks+=lightning.pytorch.callbacks.ModelCheckpoint",
            f"--trainer.callbacks.dirpath={dirpath}", "--trainer.callbacks.save_last=true",
            "--trainer.callbacks.every_n_train_steps=3", "--trainer.callbacks.save_top_k=-1"]


def _load(path: Path) -> dict:
    return torch.load(path, weights_only=True, map_location="cpu")


@pytest.mark.slow
def test_sigkill_mid_round_then_resume(tmp_path):
    ckdir = tmp_path / "ckpt"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([*BASE, "--trainer.max_epochs", "50", f"--trainer.default_root_dir={tmp_path}",
                             *_ckpt_args(ckdir)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    last = ckdir / "last.ckpt"
    deadline = time.time() + 240
    saved = None
    try:
        while time.time() < deadline:
            if proc.poll() is not None:
                pytest.fail(f"fit exited early: {proc.stderr.read().decode()[-2000:]}")
            if last.is_file():
                try:
                    ck = _load(last)
                except Exception:
                    ck = None  # being replaced right now
                if ck is not None and ck["imitation"]["round"] >= 2 and ck["global_step"] % 8 != 0:
                    # freeze the run, then re-read: a newer checkpoint (an epoch boundary) may have replaced the
                    # one just read while the machine was busy; kill only while the file on disk is mid-round
                    os.kill(proc.pid, signal.SIGSTOP)
                    try:
                        ck = _load(last)
                    except Exception:
                        ck = None
                    if ck is not None and ck["imitation"]["round"] >= 2 and ck["global_step"] % 8 != 0:
                        saved = ck
                        break
                    os.kill(proc.pid, signal.SIGCONT)
            time.sleep(0.2)
        assert saved is not None, "no mid-round checkpoint appeared in time"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # the last checkpoint on disk is complete and loadable
    ck = _load(last)
    assert ck["global_step"] == saved["global_step"]  # the run was frozen: the file on disk is the one checked
    rnd = ck["imitation"]["round"]
    goals = ck["imitation"]["goals"]
    assert goals.shape[0] == 64 * (rnd + 1)
    out = subprocess.run([*BASE, "--trainer.max_epochs", str(rnd + 2), f"--trainer.default_root_dir={tmp_path}",
                          *_ckpt_args(tmp_path / "ckpt2"), "--ckpt_path", str(last)],
                         env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    final = _load(tmp_path / "ckpt2" / "last.ckpt")
    # step-wise checkpoints fall inside epochs: the last one holds round rnd + 1 (before the final aggregation)
    assert final["imitation"]["round"] == rnd + 1
    assert final["epoch"] == rnd + 1
    assert torch.equal(final["imitation"]["goals"][: goals.shape[0]], goals)  # the same data, continued
    assert torch.equal(final["imitation"]["states"][: goals.shape[0]], ck["imitation"]["states"])
    assert final["global_step"] > ck["global_step"]
