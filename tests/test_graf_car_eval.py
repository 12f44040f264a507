"""benchmarks/graf_car_eval.py and graf_car_dagger.py's training at toy size: the BatchNorm recalibration of the shipped
car DAgger changes statistics only, network files load from a policy checkpoint too, a training round's saved
weights carry the statistics recalibrated with that round's final weights (start-sample option on) and ship with their stage's label."""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "navpose_core" / "policies" / "checkpoints" / "dagger_car.ckpt"


def _load(name: str):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(f"{name}_under_test", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def ev():
    return _load("graf_car_eval")


def test_network_weights_read_a_policy_checkpoint_and_a_network_file(ev, tmp_path):
    from_ckpt = ev.network_weights(SHIPPED)
    state = torch.load(SHIPPED, map_location="cpu", weights_only=True)["state_dict"]
    assert set(from_ckpt) == {k[len("network."):] for k in state if k.startswith("network.")}
    torch.save(from_ckpt, tmp_path / "net.pt")
    again = ev.network_weights(tmp_path / "net.pt")
    assert ev.digest(again) == ev.digest(from_ckpt)
    again["bn1.running_mean"] = again["bn1.running_mean"] + 1
    assert ev.digest(again) != ev.digest(from_ckpt)


def test_recalibration_changes_batchnorm_statistics_only(ev, tmp_path):
    out = tmp_path / "recal.pt"
    ev.recal(argparse.Namespace(samples=16, out=out, threads=1))
    new = torch.load(out, map_location="cpu", weights_only=True)
    old = ev.network_weights(SHIPPED)
    changed = {k for k in new if not torch.equal(new[k], old[k])}
    assert changed and all("running" in k or "num_batches" in k for k in changed)
    assert any("running_mean" in k for k in changed)
    assert out.with_suffix(".json").is_file()


def test_a_training_rounds_weights_hold_the_recalibrated_statistics(tmp_path):
    """round1.pt is written after the end-of-round recalibration: it equals the final policy.pt (the last round's
    aggregation adds samples but changes no weight), and its statistics differ from the warm start's."""
    out = tmp_path / "run"
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "graf_car_dagger.py"), "train", "--init-from", str(SHIPPED),
                    "--rounds", "1", "--samples-per-round", "20", "--initial-samples", "32", "--passes", "1",
                    "--seed", "1", "--round-start-fraction", "0.25", "--out", str(out), "--threads", "1"], check=True, cwd=ROOT, capture_output=True)
    round1 = torch.load(out / "round1.pt", weights_only=True)
    final = torch.load(out / "policy.pt", weights_only=True)
    assert all(torch.equal(round1[k], final[k]) for k in final)
    start = torch.load(SHIPPED, map_location="cpu", weights_only=True)["state_dict"]
    assert not torch.equal(round1["bn1.running_mean"], start["network.bn1.running_mean"])
    # ... and ships as a dagger_car file: weights_only loading, the round's network, the aggregate left out
    import shutil

    ev = _load("graf_car_eval")
    out_ckpt = tmp_path / "dagger_car.ckpt"
    shutil.copy(SHIPPED, out_ckpt)
    shutil.copy(SHIPPED.with_suffix(".json"), out_ckpt.with_suffix(".json"))
    ev.ship(argparse.Namespace(run=out, weights="round1.pt", measured=[], out=out_ckpt, threads=1, stage="session10"))
    shipped = torch.load(out_ckpt, map_location="cpu", weights_only=True)
    assert all(torch.equal(shipped["state_dict"][f"network.{k}"], v) for k, v in round1.items())
    assert shipped["imitation"]["goals"].shape[0] == 0 and shipped["hyper_parameters"]["seed"] == 1
    assert shipped["hyper_parameters"]["round_start_fraction"] == 0.25  # the start-sample recipe is recorded
    import json

    prov = json.loads(out_ckpt.with_suffix(".json").read_text())
    before = json.loads(SHIPPED.with_suffix(".json").read_text())
    assert prov["labelled_samples"] == before["labelled_samples"] + 32 and prov["seed"] == 1
    assert prov["command"][:-1] == before["command"] and len(prov["command"]) == len(before["command"]) + 1
    assert prov["seeds"]["session10_continuation"] == 1 and "session10_continuation_cpu" in prov["train_seconds"]
    assert prov["seeds"]["session9_continuation"] == before["seeds"]["session9_continuation"]
    assert "episode start" in prov["command"][-1] and "session 10" in prov["command"][-1]


def test_dagger_kwargs_add_the_start_fraction_only_when_used():
    dg = _load("graf_car_dagger")
    plain = dg.dagger_kwargs(2048, 2048, 3, 2)
    assert "round_start_fraction" not in plain  # the experiments' cache keys stay as before
    assert dg.dagger_kwargs(2048, 2048, 3, 2, 0.3) == {**plain, "round_start_fraction": 0.3}
