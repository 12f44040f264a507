"""The NOCS scorer against the reference scorer's outputs on the shared fixture."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from navpose_core.errors import DatasetError, InvalidInputError
from navpose_core.metrics.ap import voc_ap
from navpose_core.metrics.nocs_scorer import (
    ImageResult,
    load_result_file,
    list_result_files,
    pose_error,
    score_folder,
    score_results,
)
from navpose_core.testing.fixtures import fixtures_dir

FIX = fixtures_dir() / "nocs_metric"
pytestmark = pytest.mark.skipif(not FIX.is_dir(), reason=f"NOCS metric fixture not found at {FIX}")


@pytest.fixture(scope="module")
def results() -> list[ImageResult]:
    out: list[ImageResult] = []
    for p in list_result_files(FIX):
        out.extend(load_result_file(p))
    return out


@pytest.fixture(scope="module")
def compat(results):
    return score_results(results, compat=True)


@pytest.fixture(scope="module")
def default(results):
    return score_results(results, compat=False)


@pytest.fixture(scope="module")
def manifest() -> dict:
    return json.loads((FIX / "MANIFEST.json").read_text())


def test_compat_reproduces_pose_aps(compat):
    ref = np.load(FIX / "pose_aps.npy")
    assert compat.pose_aps.shape == ref.shape == (8, 62, 32)
    np.testing.assert_allclose(compat.pose_aps, ref, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(compat.pose_aps[0], 0.0)


def test_compat_reproduces_reference_json(compat):
    ref = json.loads((FIX / "reference.json").read_text())
    assert compat.files == ref["files_in_order"]
    np.testing.assert_array_equal(compat.degree_thresholds, ref["degree_thres_list"])
    np.testing.assert_allclose(compat.shift_thresholds_cm, ref["shift_thres_list"], atol=1e-12)
    n_checked = 0
    for category, row in ref["per_row"].items():
        for kind in ("rot_only_AP", "trans_only_AP", "joint_AP"):
            for entry in row[kind].values():
                deg = None if entry["deg_idx"] == 61 else entry["deg"]
                shift = None if entry["shift_idx"] == 31 else entry["shift_cm"]
                assert compat.ap(category, deg, shift) == pytest.approx(entry["value"], abs=1e-6)
                n_checked += 1
        if category != "mean":
            assert compat.n_gt[category] == row["n_gt_total"]
            assert compat.n_pred[category] == row["n_pred_total"]
            assert len(compat.category_pairs(category)) == row["n_iou_matched_pairs"]
    assert n_checked > 50


def test_pairs_and_errors_match_pair_errors_json(compat):
    ref = json.loads((FIX / "pair_errors.json").read_text())["pairs"]
    mine = {(p.file, p.category, p.pred_index, p.gt_index): p for p in compat.pairs}
    assert len(mine) == len(ref) == len(compat.pairs)
    for r in ref:
        p = mine[(r["file"], r["cls"], r["pred_index"], r["gt_index"])]
        assert p.rot_err_deg == pytest.approx(r["rot_err_deg"], abs=1e-6)
        assert p.trans_err_cm == pytest.approx(r["trans_err_cm"], abs=1e-6)
        assert p.iou == pytest.approx(r["iou_scorer"], abs=1e-6)


def test_default_differs_only_by_the_documented_iou_fix(compat, default, manifest):
    """Without NaN errors in the fixture, the default mode differs only through the axis-aligned IoU;
    the fixture documents that exact variant ('iou_axis1') and the pairs it changes."""
    summary = manifest["set_summary"]
    gone = {tuple(x[:4]) for x in summary["matched_pairs_with_textbook_aabb_iou_le_0.1 [file,cls,pred,gt,aabb_iou,scorer_iou]"]}
    new = {tuple(x[:4]) for x in summary["unmatched_same_class_pairs_with_textbook_aabb_iou_gt_0.1 [file,cls,pred,gt,aabb_iou,scorer_iou]"]}
    a = {(p.file, p.category, p.pred_index, p.gt_index) for p in compat.pairs}
    b = {(p.file, p.category, p.pred_index, p.gt_index) for p in default.pairs}
    assert a - b == gone
    assert b - a == new
    variant = {v["variant"]: v for v in manifest["sensitivity_checks"]["results"]}["iou_axis1"]
    diff = default.pose_aps - compat.pose_aps
    assert int((diff != 0).sum()) == variant["n_cells_differ"]
    assert np.abs(diff).max() == pytest.approx(variant["max_abs_diff"], abs=1e-9)
    cells = {"rot5": (5, 31), "rot10": (10, 31), "trans5": (61, 10), "5deg5cm": (5, 10), "10deg10cm": (10, 20)}
    for key, (d, s) in cells.items():
        assert diff[7, d, s] == pytest.approx(variant["mean_row_diffs"][key], abs=1e-9)
    # the can row has no IoU-affected pair, so it is identical
    np.testing.assert_array_equal(default.pose_aps[4], compat.pose_aps[4])


def test_nan_errors_count_in_compat_and_never_in_default(results, default):
    """All-zero evaluated poses (what vnav writes for classes it skips) give NaN rotation errors."""
    laptop = 5
    zeroed = []
    for r in results:
        r2 = ImageResult(**{**r.__dict__, "pred_RTs_ours": r.pred_RTs_ours.copy()})
        r2.pred_RTs_ours[r2.pred_class_ids == laptop] = 0.0
        zeroed.append(r2)
    c = score_results(zeroed, compat=True)
    d = score_results(zeroed, compat=False)
    assert np.isnan([p.rot_err_deg for p in c.category_pairs("laptop")]).all()
    assert c.ap("laptop", 0, None) == pytest.approx(1.0)  # NaN passes even a 0-degree threshold
    assert c.ap("laptop", 60, None) == pytest.approx(1.0)
    assert np.all(d.pose_aps[laptop] == 0.0)
    # other classes untouched by the NaN fix (only the IoU fix differs there)
    for row in (1, 2, 3, 4, 6):
        np.testing.assert_array_equal(d.pose_aps[row], default.pose_aps[row])


def test_drop_last_file_option():
    full = score_folder(FIX, compat=True)
    dropped = score_folder(FIX, compat=True, drop_last_file=True)
    assert len(dropped.files) == len(full.files) - 1
    assert dropped.dropped_files == ["results_real_test_scene_5_0007.pkl"]
    assert not np.array_equal(dropped.pose_aps, full.pose_aps)


def test_voc_ap_depends_on_score_order():
    # errors 1, 6, 11, 16 deg: AP@5 deg is 0.25 with descending scores, 0.0625 reversed
    matched = np.array([True, False, False, False])
    assert voc_ap(matched, np.array([0.9, 0.8, 0.7, 0.6]), 4) == pytest.approx(0.25)
    assert voc_ap(matched, np.array([0.6, 0.7, 0.8, 0.9]), 4) == pytest.approx(0.0625)


def test_rotation_error_clipped_in_default_only():
    rt = np.eye(4)
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) * (1 + 1e-15)
    rt2 = np.eye(4)
    rt2[:3, :3] = rot @ rot.T * 2.0  # identity times 2 (scale removed by cbrt(det))
    assert pose_error(rt2, rt, "camera", 1)[0] == pytest.approx(0.0, abs=1e-5)
    zero = np.zeros((4, 4))
    assert np.isnan(pose_error(zero, rt, "camera", 1, compat=False)[0])


def test_bad_records_raise(tmp_path: Path):
    with pytest.raises(DatasetError, match="missing keys"):
        ImageResult.from_dict({"gt_class_ids": np.zeros(0)}, "x.pkl")
    rec = dict(gt_class_ids=np.array([9]), gt_RTs=np.eye(4)[None], gt_scales=np.ones((1, 3)),
               pred_class_ids=np.zeros(0), pred_scores=np.zeros(0), pred_RTs=np.zeros((0, 4, 4)),
               pred_scales=np.zeros((0, 3)), pred_RTs_ours=np.zeros((0, 4, 4)))
    with pytest.raises(DatasetError, match="unknown class ids"):
        ImageResult.from_dict(rec, "x.pkl")
    with pytest.raises(DatasetError, match="no results_"):
        score_folder(tmp_path)
    (tmp_path / "results_a.pkl").write_bytes(b"")
    with pytest.raises(DatasetError, match="empty"):
        score_folder(tmp_path)
    with pytest.raises(InvalidInputError):
        score_results([], compat=False).ap("sofa")
