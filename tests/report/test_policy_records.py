"""The test loop's report: per-target records, console == report, matched targets in a comparison."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from navpose_core.data.simulator import SimulatorTargets
from navpose_core.errors import ConfigError
from navpose_core.evaluate import evaluate_policies
from navpose_core.metrics.intervals import wilson_interval
from navpose_core.policies.gd import GDPolicy
from navpose_core.policies.imitation import DAggerPolicy
from navpose_core.testing import TinyGenerator


def _trainer(tmp_path: Path) -> L.Trainer:
    return L.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False, inference_mode=False,
                     default_root_dir=str(tmp_path))


def _goals(gen, data: SimulatorTargets) -> torch.Tensor:
    prior = gen.prior()
    return prior.sample(data.num_targets, gen.latent_dim, generator=torch.Generator().manual_seed(data.seed)).as_vector()


def test_records_present_and_consistent_with_the_aps(tmp_path: Path):
    gen = TinyGenerator(image_size=16, latent_dim=2)
    torch.manual_seed(0)
    hybrid = DAggerPolicy(gen, steps=2, refine_steps=2, hidden_dim=16, report_dir=str(tmp_path / "hy"))
    data = SimulatorTargets(num_targets=6, batch_size=4, seed=5)
    trainer = _trainer(tmp_path)
    trainer.test(hybrid, datamodule=data, verbose=False)
    doc = json.loads((tmp_path / "hy" / "report.json").read_text())
    assert doc["ap_unit"] == "percent"
    entry = doc["results"]["dagger+gd2"]["tiny"]
    rows = entry["targets"]
    assert [r["index"] for r in rows] == list(range(6))
    np.testing.assert_allclose([r["goal"] for r in rows], _goals(gen, data).numpy(), atol=1e-6)  # the seeded goals
    rot = np.array([r["rotation_error_deg"] for r in rows])
    trans = np.array([r["translation_error"] for r in rows])
    for d in ("5", "10", "15", "30", "60"):
        k = int((rot <= float(d)).sum())
        assert entry["ap_rot_pct"][d] == pytest.approx(100 * k / 6)
        assert entry["ap_rot_ci95_pct"][d] == pytest.approx([100 * v for v in wilson_interval(k, 6)])
    for t in ("0.02", "0.05", "0.1"):
        assert entry["ap_trans_pct"][t] == pytest.approx(100 * float((trans <= float(t)).mean()))
    assert entry["median_rot_err_deg"] == pytest.approx(float(np.median(rot)))
    # the final state and the errors agree; the image losses before and after refinement are real numbers
    for r in rows:
        assert len(r["final"]) == 8 and r["seconds"] > 0
        assert np.isfinite(r["image_loss"]) and np.isfinite(r["image_loss_before_refinement"])
        tr = np.linalg.norm(np.array(r["final"][3:6]) - np.array(r["goal"][3:6]))
        assert tr == pytest.approx(r["translation_error"], rel=1e-5, abs=1e-6)
    assert entry["image_loss"] == "ssim_l1"
    assert entry["image_loss_mean"] == pytest.approx(np.mean([r["image_loss"] for r in rows]))
    # a policy without refinement has no "before" loss (null, never a made-up number)
    gd = GDPolicy(gen, steps=2, loss="l1", report_dir=str(tmp_path / "gd"))
    _trainer(tmp_path).test(gd, datamodule=data, verbose=False)
    gd_rows = json.loads((tmp_path / "gd" / "report.json").read_text())["results"]["gd"]["tiny"]["targets"]
    assert all(r["image_loss_before_refinement"] is None for r in gd_rows)


def test_console_equals_report(tmp_path: Path):
    gen = TinyGenerator(image_size=16, latent_dim=2)
    gd = GDPolicy(gen, steps=3, loss="l1", report_dir=str(tmp_path / "rep"))
    trainer = _trainer(tmp_path)
    trainer.test(gd, datamodule=SimulatorTargets(num_targets=4, batch_size=4), verbose=False)  # an even count
    logged = {k: float(v) for k, v in trainer.callback_metrics.items()}
    entry = json.loads((tmp_path / "rep" / "report.json").read_text())["results"]["gd"]["tiny"]
    rot = np.array([r["rotation_error_deg"] for r in entry["targets"]])
    # the median the console showed (torch's lower middle value) was not report.md's (numpy's mean of the middle
    # two): now both are the metric module's one number
    assert float(torch.tensor(rot).median()) != pytest.approx(float(np.median(rot)))
    assert logged["test/rotation_error_median_deg"] == pytest.approx(entry["median_rot_err_deg"], rel=1e-6)
    assert logged["test/AP_rot10_pct"] == pytest.approx(entry["ap_rot_pct"]["10"], rel=1e-6)
    assert logged["test/mean_AP_rot_pct"] == pytest.approx(entry["mean_ap_rot_pct"], rel=1e-6)
    assert logged["test/table1_mean_AP_rot_pct"] == pytest.approx(entry["table1_mean_ap_rot_pct"], rel=1e-6)
    assert logged["test/mean_AP_trans_pct"] == pytest.approx(entry["mean_ap_trans_pct"], rel=1e-6)
    assert logged["test/num_targets"] == entry["n"] == 4
    # the table printed on the console is report.md's
    table = gd.last_report_paths.table
    assert table in (tmp_path / "rep" / "report.md").read_text()
    assert f"| median rot err (°) | {entry['median_rot_err_deg']:.2f} |" in table


def test_comparison_uses_one_goal_tensor_and_matched_targets(tmp_path: Path):
    gen = TinyGenerator(image_size=16, latent_dim=2)
    data = SimulatorTargets(num_targets=5, batch_size=5, seed=3)
    gd = GDPolicy(gen, steps=2, loss="l1")
    gd4 = GDPolicy(gen, steps=2, loss="l1", starts=4)
    comparison = evaluate_policies([gd, gd4], data, tmp_path / "cmp", progress=False, accelerator="cpu",
                                   limits={gd4.display_name: 2})
    goals = _goals(gen, data)
    per_policy = {p: json.loads((tmp_path / "cmp" / p / "report.json").read_text())["results"][p]["tiny"]["targets"]
                  for p in ("gd", gd4.display_name)}
    # the costly policy saw the first 2 targets of the SAME goal tensor (poses and latents)
    np.testing.assert_allclose([r["goal"] for r in per_policy[gd4.display_name]], goals[:2].numpy(), atol=1e-6)
    np.testing.assert_allclose([r["goal"] for r in per_policy["gd"]], goals.numpy(), atol=1e-6)
    # (why a prefix and not a smaller data module: the prior draws every pose before any z, so 2 goals drawn on
    # their own share the first 2 poses but not their latents)
    short = _goals(gen, SimulatorTargets(num_targets=2, seed=3))
    assert torch.allclose(short[:, :6], goals[:2, :6]) and not torch.allclose(short[:, 6:], goals[:2, 6:])
    # the combined report holds every policy on the matched targets only, plus their paired differences
    doc = json.loads(comparison.paths.json.read_text())
    assert comparison.matched_targets == 2
    assert all(doc["results"][p]["tiny"]["n"] == 2 for p in doc["policies"])
    pair = doc["comparisons"]["tiny"][0]
    assert pair["n"] == 2 and {"ap_rot10", "mean_ap_rot", "table1_mean_ap_rot"} <= set(pair["differences"])
    d = pair["differences"]["ap_rot30"]
    rot_a = np.array([r["rotation_error_deg"] for r in per_policy["gd"][:2]])
    rot_b = np.array([r["rotation_error_deg"] for r in per_policy[gd4.display_name]])
    assert d["difference"] == pytest.approx(100 * ((rot_a <= 30).mean() - (rot_b <= 30).mean()))
    assert d["ci95"][0] <= d["difference"] <= d["ci95"][1]
    # the other policies on all targets, separately
    assert comparison.full_evaluations is not None and [e.n for e in comparison.full_evaluations] == [5]
    assert json.loads(comparison.full_paths.json.read_text())["policies"] == ["gd"]
    with pytest.raises(ConfigError, match="ONE data module"):
        evaluate_policies([gd], [data], tmp_path / "x")
    with pytest.raises(ConfigError, match="limits name no policy"):
        evaluate_policies([gd], data, tmp_path / "x", limits={"gd32": 1})
