"""torchmetrics pose metrics: values, and the same numbers on 2 gloo processes as on 1."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from navpose_core.errors import InvalidInputError
from navpose_core.metrics.ap import voc_ap
from navpose_core.metrics.pose_metrics import PoseAPMetric, PoseErrorMetric


def _data(n: int = 40, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    rot = torch.rand(n, generator=g, dtype=torch.float64) * 70
    trans = torch.rand(n, generator=g, dtype=torch.float64) * 20
    cls = torch.randint(1, 4, (n,), generator=g)
    score = torch.randperm(n, generator=g).double() / n + 0.01
    return rot, trans, cls, score


def test_values_against_direct_computation():
    rot, trans, cls, score = _data()
    m = PoseAPMetric()
    m.update(rot[:15], trans[:15], cls[:15], score[:15])
    m.update(rot[15:], trans[15:], cls[15:], score[15:])
    out = m.compute()
    aps = []
    for c in (1, 2, 3):
        sel = (cls == c).numpy()
        aps.append(voc_ap(rot.numpy()[sel] <= 10, score.numpy()[sel], int(sel.sum())))
    assert out["ap_rot@10"].item() == pytest.approx(np.mean(aps))
    assert out["frac_rot@10"].item() == pytest.approx((rot <= 10).double().mean().item())
    assert out["mean_rot_err_deg"].item() == pytest.approx(rot.mean().item())
    assert out["median_trans_err"].item() == pytest.approx(np.median(trans.numpy()))
    mean_rot = np.mean([out[f"ap_rot@{d}"].item() for d in (5, 10, 15, 30, 60)])
    assert out["mean_ap_rot"].item() == pytest.approx(mean_rot)
    assert out["ap_rot@60"] >= out["ap_rot@5"]


def test_without_scores_ap_is_the_fraction_and_nan_never_counts():
    m = PoseAPMetric(rotation_thresholds=(5, 10), translation_thresholds=(1.0,))
    m.update(torch.tensor([1.0, 7.0, float("nan"), 20.0]), torch.tensor([0.5, 0.5, 0.1, 0.1]))
    out = m.compute()
    assert out["ap_rot@5"].item() == pytest.approx(0.25)
    assert out["ap_rot@10"].item() == pytest.approx(0.5)
    assert out["ap_joint@10_1"].item() == pytest.approx(0.5)
    assert out["n_nan"].item() == 1
    e = PoseErrorMetric(rotation_thresholds=(5,), translation_thresholds=(1,))
    e.update(torch.tensor([1.0, 7.0]), torch.tensor([0.5, 2.0]))
    assert e.compute()["frac_trans@1"].item() == pytest.approx(0.5)


def test_bad_updates():
    m = PoseAPMetric()
    with pytest.raises(InvalidInputError):
        m.update(torch.zeros(3), torch.zeros(2))
    m.update(torch.zeros(2), torch.zeros(2), score=torch.ones(2))
    m.update(torch.zeros(2), torch.zeros(2))
    with pytest.raises(InvalidInputError, match="every sample or for none"):
        m.compute()


def _worker(rank: int, world: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    rot, trans, cls, score = _data()
    m = PoseAPMetric()
    idx = torch.arange(rank, len(rot), world)  # uneven shards would work too
    half = len(idx) // 2
    for part in (idx[:half], idx[half:]):
        m.update(rot[part], trans[part], cls[part], score[part])
    out = m.compute()
    torch.save({k: v.item() for k, v in out.items()}, os.path.join(out_dir, f"rank{rank}.pt"))
    dist.destroy_process_group()


def test_two_gloo_processes_match_one(tmp_path: Path):
    # fork: the children inherit the imported modules (spawn would re-import torch in each)
    mp.start_processes(_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True,
                       start_method="fork")
    rot, trans, cls, score = _data()
    single = PoseAPMetric()
    single.update(rot, trans, cls, score)
    ref = {k: v.item() for k, v in single.compute().items()}
    for rank in (0, 1):
        got = torch.load(tmp_path / f"rank{rank}.pt", weights_only=True)
        assert got.keys() == ref.keys()
        for k in ref:
            assert got[k] == pytest.approx(ref[k], abs=1e-12), k


# ------------------------------------------------------------------ NavigationMetric: per-target records
def _records_data(n: int = 23, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    return {"index": torch.randperm(n, generator=g), "rot": torch.rand(n, generator=g, dtype=torch.float64) * 90,
            "trans": torch.rand(n, generator=g, dtype=torch.float64) * 0.2,
            "goal": torch.randn(n, 8, generator=g), "final": torch.randn(n, 8, generator=g),
            "loss": torch.rand(n, generator=g), "before": torch.rand(n, generator=g)}


def _feed(m, d, rows) -> None:
    for part in torch.split(rows, 5):
        m.update(d["index"][part], d["rot"][part], d["trans"][part], 0.25, d["goal"][part], d["final"][part],
                 d["loss"][part], d["before"][part])


def test_navigation_metric_records_sorted_and_consistent():
    from navpose_core.metrics.pose_metrics import NavigationMetric, summarize_records

    d = _records_data()
    m = NavigationMetric(image_loss_name="ssim_l1")
    _feed(m, d, torch.arange(23))
    rec = m.compute()
    order = torch.argsort(d["index"]).numpy()
    assert rec.n == 23 and list(rec.index) == list(range(23))
    np.testing.assert_allclose(rec.rotation_error_deg, d["rot"].numpy()[order])
    np.testing.assert_allclose(rec.goal, d["goal"].double().numpy()[order])
    np.testing.assert_allclose(rec.image_loss_before_refinement, d["before"].double().numpy()[order])
    assert rec.image_loss_name == "ssim_l1" and np.all(rec.seconds == 0.25)
    s = summarize_records(rec, "normalised")
    assert s.ap_rot[10.0] == pytest.approx(float((d["rot"] <= 10).double().mean()))
    assert s.ap_trans[0.05] == pytest.approx(float((d["trans"] <= 0.05).double().mean()))
    sub = rec.subset(np.array([3, 1]))
    assert list(sub.index) == [3, 1] and sub.rotation_error_deg[0] == rec.rotation_error_deg[3]
    with pytest.raises(InvalidInputError, match="shared targets"):
        rec.subset(np.array([99]))
    m2 = NavigationMetric()
    m2.update(torch.tensor([0, 1]), torch.zeros(2), torch.zeros(2), 0.1, torch.zeros(2, 8), torch.zeros(2, 8))
    assert np.isnan(m2.compute().image_loss).all()  # no loss given: NaN, never a fake number


def _records_worker(rank: int, world: int, init_file: str, out_dir: str) -> None:
    from navpose_core.metrics.pose_metrics import NavigationMetric

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    d = _records_data()
    m = NavigationMetric()
    _feed(m, d, torch.arange(rank, 23, world))  # uneven shards: 12 and 11 targets
    rec = m.compute()
    torch.save({"index": torch.from_numpy(rec.index), "rot": torch.from_numpy(rec.rotation_error_deg),
                "goal": torch.from_numpy(rec.goal), "before": torch.from_numpy(rec.image_loss_before_refinement)},
               os.path.join(out_dir, f"nav{rank}.pt"))
    dist.destroy_process_group()


def test_navigation_metric_two_gloo_processes_match_one(tmp_path: Path):
    from navpose_core.metrics.pose_metrics import NavigationMetric

    mp.start_processes(_records_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True,
                       start_method="fork")
    d = _records_data()
    single = NavigationMetric()
    _feed(single, d, torch.arange(23))
    ref = single.compute()
    for rank in (0, 1):
        got = torch.load(tmp_path / f"nav{rank}.pt", weights_only=True)
        assert got["index"].tolist() == list(ref.index)  # every rank has every target, once
        np.testing.assert_allclose(got["rot"].numpy(), ref.rotation_error_deg, atol=0)
        np.testing.assert_allclose(got["goal"].numpy(), ref.goal, atol=0)
        np.testing.assert_allclose(got["before"].numpy(), ref.image_loss_before_refinement, atol=0)
