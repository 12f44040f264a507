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
