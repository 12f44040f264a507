"""Lightning DDP on CPU (gloo, 2 processes): DAgger aggregation per rank, checkpoints, metrics."""

import json

import lightning as L
import pytest
import torch

from navpose_core.data.simulator import SimulatorTargets
from navpose_core.policies.gd import GDPolicy
from navpose_core.policies.imitation import DAggerPolicy
from navpose_core.testing import TinyGenerator


def _trainer(tmp_path, devices: int, **kw) -> L.Trainer:
    strategy = "ddp_spawn" if devices > 1 else "auto"
    return L.Trainer(accelerator="cpu", devices=devices, strategy=strategy, logger=False, enable_progress_bar=False,
                     enable_model_summary=False, default_root_dir=str(tmp_path), inference_mode=False,
                     use_distributed_sampler=False, reload_dataloaders_every_n_epochs=1, **kw)


@pytest.mark.slow
def test_dagger_ddp_aggregates_per_rank_and_checkpoints_once(tmp_path):
    gen = TinyGenerator(image_size=16, latent_dim=2)
    policy = DAggerPolicy(gen, steps=2, samples_per_round=24, batch_size=12, hidden_dim=16)
    ckpt_dir = tmp_path / "ckpt"
    trainer = _trainer(tmp_path, 2, max_epochs=2, limit_val_batches=0,
                       callbacks=[L.pytorch.callbacks.ModelCheckpoint(dirpath=ckpt_dir, save_last=True)])
    trainer.fit(policy, datamodule=SimulatorTargets(num_targets=4, num_val_targets=0))
    files = sorted(p.name for p in ckpt_dir.iterdir())
    assert "last.ckpt" in files and not any(".tmp" in f for f in files)
    ckpt = torch.load(ckpt_dir / "last.ckpt", weights_only=True)
    data = ckpt["imitation"]
    assert data["world_size"] == 2 and data["round"] == 2
    goals, states = data["goals"], data["states"]
    assert goals.shape == (2, 24 * 3, 8)  # per rank: round 0 + 2 rounds of 24
    pairs = torch.cat([goals, states], dim=-1).reshape(-1, 16)
    assert torch.unique(pairs, dim=0).shape[0] == pairs.shape[0]  # no sample duplicated across ranks
    # resuming on one process keeps every sample
    resumed = DAggerPolicy(gen, steps=2, samples_per_round=24, batch_size=12, hidden_dim=16)
    resumed.on_load_checkpoint(ckpt)
    assert len(resumed.aggregate) == 2 * 24 * 3


@pytest.mark.slow
def test_test_metrics_equal_on_one_and_two_processes(tmp_path):
    gen = TinyGenerator(image_size=16, latent_dim=2)
    reports = []
    for devices in (1, 2):
        out = tmp_path / f"d{devices}"
        policy = GDPolicy(gen, steps=3, loss="l1", report_dir=str(out))
        _trainer(tmp_path, devices).test(policy, datamodule=SimulatorTargets(num_targets=10, batch_size=3),
                                         verbose=False)
        reports.append(json.loads((out / "report.json").read_text()))
    one, two = reports

    def numbers(rep):
        text = json.dumps(rep, sort_keys=True)
        data = json.loads(text)
        return data
    a = numbers(one)
    b = numbers(two)
    ea = a["evaluations"] if "evaluations" in a else a
    eb = b["evaluations"] if "evaluations" in b else b
    assert _strip_timing(ea) == _strip_timing(eb)


def _strip_timing(obj):
    if isinstance(obj, dict):
        return {k: _strip_timing(v) for k, v in obj.items() if "second" not in k and "time" not in k
                and k not in ("created", "meta")}
    if isinstance(obj, list):
        return [_strip_timing(v) for v in obj]
    if isinstance(obj, float):
        return round(obj, 6)
    return obj
