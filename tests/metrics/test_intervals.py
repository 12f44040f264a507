"""95 % intervals: Wilson on known cases, bootstrap, the paired difference on matched targets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navpose_core.errors import InvalidInputError
from navpose_core.metrics.intervals import (bootstrap_interval, paired_difference, stratified_bootstrap_interval,
                                            wilson_interval)
from navpose_core.metrics.pose_summary import summarize


def test_wilson_known_values():
    # Wilson (1927) / Newcombe (1998) table: 81 of 263 -> (0.2553, 0.3662); 15 of 148 -> (0.0624, 0.1605)
    lo, hi = wilson_interval(81, 263)
    assert lo == pytest.approx(0.2553, abs=5e-5) and hi == pytest.approx(0.3662, abs=5e-5)
    lo, hi = wilson_interval(15, 148)
    assert lo == pytest.approx(0.0624, abs=5e-5) and hi == pytest.approx(0.1605, abs=5e-5)
    # the closed form at p = 1/2, n = 10: centre 0.5, half-width z sqrt(1/40 + z^2/400) / (1 + z^2/10)
    z = 1.959963984540054
    half = z * math.sqrt(0.025 + z * z / 400) / (1 + z * z / 10)
    assert wilson_interval(5, 10) == pytest.approx((0.5 - half, 0.5 + half), abs=1e-12)


def test_wilson_edges():
    lo, hi = wilson_interval(0, 20)
    z2 = 1.959963984540054 ** 2
    assert lo == 0.0 and hi == pytest.approx(z2 / (20 + z2), abs=1e-12)  # 0/n: upper bound z^2 / (n + z^2)
    lo, hi = wilson_interval(20, 20)
    assert hi == 1.0 and lo == pytest.approx(20 / (20 + z2), abs=1e-12)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(InvalidInputError):
        wilson_interval(3, 2)
    # wider with fewer targets, always around the estimate
    assert np.diff(wilson_interval(3, 6))[0] > np.diff(wilson_interval(30, 60))[0]


def test_bootstrap_is_seeded_and_brackets_the_mean():
    x = np.random.default_rng(1).random(50)
    a, b = bootstrap_interval(x), bootstrap_interval(x)
    assert a == b and a[0] < x.mean() < a[1]
    assert bootstrap_interval(np.ones(10)) == (1.0, 1.0)
    # (N, K): the mean over K per target
    hits = np.zeros((8, 3))
    hits[:4] = 1
    lo, hi = bootstrap_interval(hits)
    assert lo < 0.5 < hi
    assert all(math.isnan(v) for v in bootstrap_interval(np.zeros(0)))
    lo, hi = stratified_bootstrap_interval([np.ones(5), np.zeros(7)])
    assert lo == hi == pytest.approx(0.5)


def test_paired_difference():
    rng = np.random.default_rng(0)
    base = rng.random(200) < 0.5
    better = base | (rng.random(200) < 0.12)  # b plus hits on ~12 % of its misses, target by target
    d = paired_difference(better, base)
    assert d.n == 200 and d.difference == pytest.approx(better.mean() - base.mean())
    assert d.low > 0 and d.above() and not d.below()
    # the paired interval is much narrower than the two unpaired Wilson intervals suggest
    wa, wb = wilson_interval(int(better.sum()), 200), wilson_interval(int(base.sum()), 200)
    assert d.high - d.low < (wa[1] - wa[0])
    assert wa[0] < wb[1]  # unpaired intervals overlap, the paired difference is still resolved
    same = paired_difference(base, base)
    assert same.difference == 0 and same.low == same.high == 0 and not same.above() and not same.below()
    noisy = paired_difference(rng.random(10) < 0.5, rng.random(10) < 0.5)
    assert noisy.low <= noisy.difference <= noisy.high
    assert paired_difference(base, better).below()
    with pytest.raises(InvalidInputError, match="same targets"):
        paired_difference(np.zeros(3), np.zeros(4))
    assert paired_difference(np.zeros(0), np.zeros(0)).n == 0
    assert d.as_dict(100.0)["difference"] == pytest.approx(100 * d.difference)


def test_summary_intervals_match_wilson_and_bracket_every_ap():
    rot = np.array([1.0, 4.0, 8.0, 12.0, 20.0, 40.0, 70.0, float("nan")])
    trans = np.array([0.01, 0.03, 0.04, 0.2, 0.01, 0.06, 0.5, 0.0])
    s = summarize(rot, trans, None, (5, 10, 15, 30, 60), (0.02, 0.05, 0.1), shift_unit="normalised")
    assert s.ap_rot[10] == pytest.approx(3 / 8)
    assert s.ap_rot_ci[10] == pytest.approx(wilson_interval(3, 8))  # NaN = a miss
    assert s.ap_trans_ci[0.05] == pytest.approx(wilson_interval(4, 8))
    assert s.joint_ap_ci[(10, 0.05)] == pytest.approx(wilson_interval(3, 8))
    assert s.table1_mean_ap_rot == pytest.approx(np.mean([s.ap_rot[d] for d in (10, 30, 60)]))
    for v, (lo, hi) in [(s.mean_ap_rot, s.mean_ap_rot_ci), (s.table1_mean_ap_rot, s.table1_mean_ap_rot_ci),
                        (s.mean_ap_trans, s.mean_ap_trans_ci)]:
        assert lo <= v <= hi
    scored = summarize(rot, trans, np.linspace(1, 0, 8), (10, 30, 60), (0.05,))
    for d in (10, 30, 60):
        lo, hi = scored.ap_rot_ci[d]
        assert 0 <= lo <= hi <= 1
    assert "bootstrap" in scored.interval_kind
