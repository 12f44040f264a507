"""Crop and state-to-pose conversion, checked against a transcription of the reference code."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.spatial.transform import Rotation

from navpose_core.crop_camera import (
    CATEGORY_MEAN_SCALES,
    REAL275_INTRINSICS,
    CropInfo,
    crop_object,
    pose_matrix,
    crop_state_to_camera_pose,
)
from navpose_core.errors import ImageError, InvalidInputError
from navpose_core.state import NavState


def _reference_crop(image, mask, bbox, size):
    """vnav runner.py eval_nocs l.125-141 (CPU)."""
    image_mask = image.copy()
    image_mask[mask == 0, :] = 255
    image_mask = image_mask[bbox[0]:bbox[2], bbox[1]:bbox[3], :]
    a = (torch.from_numpy(image_mask.astype(np.float32)).unsqueeze(0).permute(0, 3, 1, 2) / 255) * 2 - 1
    _, c, h, w = a.shape
    s = max(h, w) + 30
    a = F.pad(a, [(s - w) // 2, (s - w) - (s - w) // 2, (s - h) // 2, (s - h) - (s - h) // 2], value=1)
    return F.interpolate(a, size=size, mode="bilinear")[0], s


def _reference_pose(states_deg, bbox, s, intrinsics, mean_scale):
    """vnav runner.py l.166-186; states = [-azi-90, elev+180, -inplane (deg), tx, ty, s]."""
    rt = np.zeros((4, 4))
    rt[:3, :3] = Rotation.from_euler("yxz", states_deg[:3], degrees=True).as_matrix()
    angle = -states_deg[2] / 180 * np.pi
    st = states_deg
    mat = np.array([[st[5] * np.cos(angle), -st[5] * np.sin(angle), st[5] * st[3]],
                    [st[5] * np.sin(angle), st[5] * np.cos(angle), st[5] * st[4]], [0, 0, 1]])
    inv = np.linalg.inv(mat)
    u = (bbox[1] + bbox[3]) / 2 + inv[0, 2] * s / 2
    v = (bbox[0] + bbox[2]) / 2 + inv[1, 2] * s / 2
    z = 64 / (s / st[5]) * (intrinsics[0, 0] + intrinsics[1, 1]) / 2 / 70.0 * mean_scale
    rt[2, 3] = z
    rt[0, 3] = (u - intrinsics[0, 2]) / intrinsics[0, 0] * z
    rt[1, 3] = (v - intrinsics[1, 2]) / intrinsics[1, 1] * z
    rt[3, 3] = 1
    return rt


@pytest.fixture()
def scene():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(120, 160, 3), dtype=np.uint8)
    mask = np.zeros((120, 160), dtype=bool)
    mask[30:71, 50:121] = True
    mask[40:45, 60:70] = False
    return image, mask


def test_crop_matches_reference(scene):
    image, mask = scene
    bbox = (28, 47, 73, 124)
    crop, info = crop_object(image, mask, bbox, size=64)
    ref, s = _reference_crop(image, mask, bbox, 64)
    assert crop.shape == (3, 64, 64) and crop.dtype == torch.float32
    torch.testing.assert_close(crop, ref, rtol=0, atol=1e-6)
    assert info.side == s == 77 + 30
    assert info.pad == ((s - 77) // 2, (s - 77) - (s - 77) // 2, (s - 45) // 2, (s - 45) - (s - 45) // 2)
    assert info.center_xy == ((47 + 124) / 2, (28 + 73) / 2)


def test_crop_without_resize_is_masked_white_padded_square(scene):
    image, mask = scene
    box_h, box_w = 41, 71  # tight box of the mask
    crop, info = crop_object(image, mask, None, size=box_w + 30)
    assert info.box == (30, 50, 71, 121) and info.side == box_w + 30
    left, _, top, _ = info.pad
    expected = torch.from_numpy(image[30:71, 50:121].astype(np.float32)).permute(2, 0, 1) / 255 * 2 - 1
    inner = crop[:, top:top + box_h, left:left + box_w]
    m = torch.from_numpy(mask[30:71, 50:121])
    torch.testing.assert_close(inner[:, m], expected[:, m], rtol=0, atol=1e-6)
    assert torch.all(inner[:, ~m] == 1.0)
    assert torch.all(crop[:, :top] == 1.0) and torch.all(crop[:, top + box_h:] == 1.0)
    assert crop.min() >= -1 and crop.max() <= 1


@pytest.mark.parametrize("category", ["laptop", "bowl"])
def test_pose_matches_reference(category):
    torch.manual_seed(0)
    b = 5
    az = torch.empty(b).uniform_(-math.pi / 2, math.pi / 2)
    el = torch.empty(b).uniform_(0, math.pi / 2)
    ip = torch.empty(b).uniform_(-0.8, 0.8)
    txy = torch.empty(b, 2).uniform_(-0.2, 0.2)
    s = torch.empty(b, 1).uniform_(0.9, 1.2)
    state = NavState(torch.stack([az, el, ip], 1).double(), torch.cat([txy, s], 1).double(), torch.zeros(b, 16).double())
    infos = [CropInfo(box=(100 + 7 * i, 200 - 3 * i, 180 + 11 * i, 300 + i), side=0, pad=(0, 0, 0, 0),
                      crop_hw=(0, 0), size=64, image_hw=(480, 640)) for i in range(b)]
    infos = [CropInfo(c.box, max(c.box[2] - c.box[0], c.box[3] - c.box[1]) + 30, c.pad, c.crop_hw, 64, c.image_hw)
             for c in infos]
    k = np.array(REAL275_INTRINSICS)
    scale = CATEGORY_MEAN_SCALES[category]
    r, t = crop_state_to_camera_pose(state, infos, k, scale)
    rt = pose_matrix(r, t)
    for i in range(b):
        deg = np.degrees([-az[i].item() - math.pi / 2, el[i].item() + math.pi, -ip[i].item()])
        states = [*deg, txy[i, 0].item(), txy[i, 1].item(), s[i, 0].item()]
        ref = _reference_pose(states, infos[i].box, infos[i].side, k, scale)
        np.testing.assert_allclose(rt[i].numpy(), ref, rtol=0, atol=1e-9)


def test_pose_is_differentiable_and_validates():
    state = NavState(torch.zeros(1, 3, requires_grad=True), torch.tensor([[0.1, -0.1, 1.0]], requires_grad=True),
                     torch.zeros(1, 4))
    info = CropInfo((10, 10, 50, 70), 90, (15, 15, 25, 25), (40, 60), 64, (480, 640))
    r, t = crop_state_to_camera_pose(state, info, REAL275_INTRINSICS, 0.3)
    t.sum().backward()
    assert state.translation.grad is not None and torch.isfinite(state.translation.grad).all()
    with pytest.raises(InvalidInputError, match="intrinsics"):
        crop_state_to_camera_pose(state, info, np.eye(2), 0.3)
    with pytest.raises(InvalidInputError, match="crop_info"):
        crop_state_to_camera_pose(state, [info, info], REAL275_INTRINSICS, 0.3)


def test_crop_bad_inputs(scene):
    image, mask = scene
    with pytest.raises(ImageError, match="empty"):
        crop_object(image, np.zeros_like(mask))
    with pytest.raises(ImageError, match="does not match"):
        crop_object(image, mask[:-1])
    with pytest.raises(ImageError, match=r"\(H, W, 3\)"):
        crop_object(np.zeros((10, 10, 4), np.uint8))
    with pytest.raises(ImageError, match="uint8"):
        crop_object(image.astype(np.float32))
    with pytest.raises(ImageError, match="outside"):
        crop_object(image, None, (200, 0, 210, 10))
