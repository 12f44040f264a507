"""REAL275 reading, NOCS export and the round trip through the scorer, on a tiny layout built here."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from navpose_core.errors import DatasetError, ImageError
from navpose_core.metrics.nocs_scorer import SYNSET_NAMES, pose_error, score_folder
from navpose_core.metrics.pose_summary import summarize
from navpose_core.nocs.export import results_name, write_result
from navpose_core.nocs.real275 import Real275Dataset
from navpose_core.safe_pickle import safe_load

H, W = 96, 128
# per image: [(class name, box y1 x1 y2 x2, score)]
LAYOUT = {
    ("scene_1", 0): [("laptop", (10, 10, 50, 60), 0.91), ("bowl", (55, 70, 90, 120), 0.62)],
    ("scene_1", 1): [("laptop", (20, 30, 70, 90), 0.55), ("mug", (5, 90, 40, 125), 0.80)],
    ("scene_2", 0): [("bowl", (30, 20, 80, 70), 0.97), ("laptop", (40, 75, 90, 125), 0.73), ("mug", (2, 2, 30, 30), 0.44)],
}


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _random_rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def build(root: Path, seed: int = 0) -> dict:
    """Write real_test/ and nocs_det/; return the poses to 'predict' and their designed errors."""
    rng = np.random.default_rng(seed)
    truth = {}
    for (scene, idx), objs in LAYOUT.items():
        d = root / "real_test" / scene
        d.mkdir(parents=True, exist_ok=True)
        stem = f"{idx:04d}"
        cv2.imwrite(str(d / f"{stem}_color.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        inst = np.full((H, W), 255, np.uint8)
        masks = np.zeros((H, W, len(objs)), dtype=np.uint8)
        gt_rts, gt_scales, pred_rts, ours, errs = [], [], [], {}, []
        for k, (cat, (y1, x1, y2, x2), _) in enumerate(objs):
            masks[y1 + 2:y2 - 2, x1 + 2:x2 - 2, k] = 1
            inst[masks[:, :, k] > 0] = k + 1
            r = _random_rotation(rng)
            t = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.6, 1.0)])
            ext = rng.uniform(0.5, 1.0, 3)
            ext /= np.linalg.norm(ext)
            size = 0.25
            gt = np.eye(4)
            gt[:3, :3], gt[:3, 3] = size * r, t
            pr = gt.copy()
            pr[:3, 3] += rng.normal(scale=0.005, size=3)
            angle = float(rng.uniform(1.0, 70.0))
            shift = rng.normal(size=3)
            shift *= rng.uniform(0.01, 0.18) / np.linalg.norm(shift)
            o = np.eye(4)
            o[:3, :3], o[:3, 3] = r @ _rx(np.radians(angle)), t + shift
            gt_rts.append(gt), gt_scales.append(ext), pred_rts.append(pr)
            ours[k] = o
            errs.append((cat, angle, 100 * np.linalg.norm(shift)))
        cv2.imwrite(str(d / f"{stem}_mask.png"), inst)
        (d / f"{stem}_meta.txt").write_text("".join(f"{k + 1} {SYNSET_NAMES.index(c)} obj_{k}\n" for k, (c, _, _) in enumerate(objs)))
        cv2.imwrite(str(d / f"{stem}_coord.png"), np.zeros((H, W, 3), np.uint8))
        cv2.imwrite(str(d / f"{stem}_depth.png"), np.zeros((H, W), np.uint16))
        ids = np.array([SYNSET_NAMES.index(c) for c, _, _ in objs], dtype=np.int32)
        rec = {
            "image_path": f"data/real/test/{scene}/{stem}", "image_id": idx,
            "gt_class_ids": ids.copy(), "gt_RTs": np.array(gt_rts), "gt_scales": np.array(gt_scales),
            "gt_handle_visibility": np.ones(len(objs), dtype=np.int64),
            "gt_bboxes": np.array([b for _, b, _ in objs], dtype=np.int32),
            "pred_bboxes": np.array([b for _, b, _ in objs], dtype=np.int32), "pred_class_ids": ids,
            "pred_scores": np.array([s for _, _, s in objs], dtype=np.float32),
            "pred_RTs": np.array(pred_rts), "pred_scales": np.array(gt_scales), "pred_mask": masks,
        }
        det = root / "nocs_det"
        det.mkdir(exist_ok=True)
        name = results_name(scene, idx)
        (det / name).write_bytes(pickle.dumps(rec, protocol=4))
        truth[name] = (ours, errs)
    return truth


def test_reads_layout_and_crops(tmp_path: Path):
    build(tmp_path)
    ds = Real275Dataset(tmp_path)
    assert len(ds) == 3
    images = list(ds)
    assert [im.record.name for im in images] == sorted(results_name(s, i) for s, i in LAYOUT)
    dets = [d for im in images for d in im.detections]
    assert len(dets) == sum(len(v) for v in LAYOUT.values()) and not ds.skipped
    d0 = images[0].detections[0]
    assert d0.category == "laptop" and d0.crop.shape == (3, 64, 64) and d0.crop_info.box == (10, 10, 50, 60)
    assert d0.image.image_path == tmp_path / "real_test" / "scene_1" / "0000_color.png"
    # the crop is white outside the mask
    assert float(d0.crop[:, 0, 0].min()) == 1.0 and float(d0.crop.min()) < 0.9
    only = list(Real275Dataset(tmp_path, categories=["mug"]).iter_detections())
    assert [d.category for d in only] == ["mug", "mug"]


def test_round_trip_export_rescore_equals_direct(tmp_path: Path):
    truth = build(tmp_path / "data")
    out = tmp_path / "results"
    for im in Real275Dataset(tmp_path / "data"):
        poses = {d.det_index: truth[im.record.name][0][d.det_index] for d in im.detections}
        path = write_result(im.record.record, poses, out, im.record.name)
        saved = safe_load(path)
        assert "pred_mask" not in saved and saved["pred_RTs_ours"].shape == (len(poses), 4, 4)
    for compat in (False, True):
        score = score_folder(out, compat=compat)
        for cat in ("laptop", "bowl", "mug"):
            rot, trans, scores = [], [], []
            for name, (ours, errs) in truth.items():
                rec = safe_load(tmp_path / "data" / "nocs_det" / name)
                for k, (c, angle, shift) in enumerate(errs):
                    if c != cat:
                        continue
                    r_err, t_err = pose_error(ours[k], rec["gt_RTs"][k], c, 1)
                    assert r_err == pytest.approx(angle, abs=1e-6) and t_err == pytest.approx(shift, abs=1e-6)
                    rot.append(r_err), trans.append(t_err), scores.append(rec["pred_scores"][k])
            direct = summarize(np.array(rot), np.array(trans), np.array(scores), (5, 10, 15, 30, 60), (5, 10, 15))
            for d, v in direct.ap_rot.items():
                assert score.ap(cat, d, None) == pytest.approx(v, abs=1e-9)
            for s, v in direct.ap_trans.items():
                assert score.ap(cat, None, s) == pytest.approx(v, abs=1e-9)
            for (d, s), v in direct.joint_ap.items():
                assert score.ap(cat, d, s) == pytest.approx(v, abs=1e-9)


def test_unevaluated_detections_are_zero(tmp_path: Path):
    build(tmp_path)
    im = next(iter(Real275Dataset(tmp_path)))
    path = write_result(im.record.record, {0: np.eye(4)}, tmp_path / "out", im.record.name)
    rts = safe_load(path)["pred_RTs_ours"]
    assert np.array_equal(rts[0], np.eye(4)) and not rts[1].any()


def _det(root: Path, name: str) -> tuple[Path, dict]:
    p = root / "nocs_det" / name
    return p, pickle.loads(p.read_bytes())


def test_bad_inputs(tmp_path: Path):
    build(tmp_path)
    first = results_name("scene_1", 0)
    second = results_name("scene_1", 1)
    third = results_name("scene_2", 0)
    # empty mask of one detection: error naming the file, or a counted skip
    p, rec = _det(tmp_path, first)
    rec["pred_mask"][:, :, 1] = 0
    p.write_bytes(pickle.dumps(rec))
    with pytest.raises(ImageError, match=first):
        list(Real275Dataset(tmp_path))
    ds = Real275Dataset(tmp_path, on_error="skip")
    dets = list(ds.iter_detections())
    assert len(dets) == 6 and len(ds.skipped) == 1 and ds.skipped[0].det_index == 1 and "empty" in ds.skipped[0].reason
    # unknown class id
    rec["pred_mask"][:, :, 1] = 1
    rec["pred_class_ids"] = np.array([5, 9], dtype=np.int32)
    p.write_bytes(pickle.dumps(rec))
    with pytest.raises(DatasetError, match="unknown class id 9"):
        list(Real275Dataset(tmp_path))
    # mask size mismatch
    p2, rec2 = _det(tmp_path, second)
    rec2["pred_mask"] = rec2["pred_mask"][:-1]
    p2.write_bytes(pickle.dumps(rec2))
    with pytest.raises(DatasetError, match="pred_mask has shape"):
        Real275Dataset(tmp_path).load(1)
    # corrupt pickle
    p3 = tmp_path / "nocs_det" / third
    good = p3.read_bytes()
    p3.write_bytes(good[:100])
    with pytest.raises(DatasetError, match=third):
        Real275Dataset(tmp_path).load(2)
    ds = Real275Dataset(tmp_path, on_error="skip")
    assert ds.load(2) is None and ds.skipped[-1].file == third
    # undecodable and missing image
    p3.write_bytes(good)
    color = tmp_path / "real_test" / "scene_2" / "0000_color.png"
    color.write_bytes(b"not a png")
    with pytest.raises(ImageError, match="0000_color.png"):
        Real275Dataset(tmp_path).load(2)
    color.unlink()
    with pytest.raises(DatasetError, match="image not found"):
        Real275Dataset(tmp_path).load(2)
    with pytest.raises(DatasetError, match="nocs_det"):
        Real275Dataset(tmp_path / "nowhere")
