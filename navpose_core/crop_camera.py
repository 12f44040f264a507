"""The camera of a real photo seen through a detection crop: the generator's target crop, and the final state's
camera pose.

Not the camera of navpose's own synthetic renders: that is :mod:`navpose_core.data.synth_camera`.

Both follow the reference code exactly (Chen et al. ``eval.py`` l.115-143 = vnav ``runner.py``
l.139-186; ``docs/original_code.md`` §1.3):

* crop: the mask is applied with a white background, the box ``(y1, x1, y2, x2)`` is cut out
  (``image[y1:y2, x1:x2]``), padded with white to a square of side ``s_c = max(h, w) + 30``
  (left/top ``(s_c - w) // 2``, the rest right/bottom) and resized bilinearly to the generator's size.
* pose: ``R = state_rotation_matrix(state.rotation)``; the object's image centre is the box centre
  plus ``M^-1[:2, 2] * s_c / 2`` with ``M = s [[cos a, -sin a, tx], [sin a, cos a, ty], [0, 0, 1/s]]``
  (a = in-plane angle); depth ``Z = render_size * s / s_c * (fx + fy) / 2 / render_focal * mean_scale``;
  ``X = (u - cx) / fx * Z``, ``Y = (v - cy) / fy * Z``.

Convention: pixel coordinates (x right, y down), boxes (y1, x1, y2, x2) with exclusive ends as
NOCS writes them; OpenCV camera (x right, y down, z forward); translations in metres (the mean
scales are NOCS object sizes, the bbox diagonal, in metres); crops RGB float in [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from kornia.geometry.conversions import Rt_to_matrix4x4
from torch import Tensor

from navpose_core.errors import ImageError, InvalidInputError
from navpose_core.geometry import state_rotation_matrix
from navpose_core.io import uint8_to_signed
from navpose_core.state import NavState

#: Average NOCS object scales per category, from the synthetic CAMERA training set (metres).
CATEGORY_MEAN_SCALES: dict[str, float] = {
    "bottle": 0.34, "bowl": 0.21, "camera": 0.19, "can": 0.15, "laptop": 0.46, "mug": 0.17,
}
#: NOCS REAL275 camera intrinsics (640 x 480), pixels.
REAL275_INTRINSICS: tuple[tuple[float, float, float], ...] = (
    (591.0125, 0.0, 322.525), (0.0, 590.16775, 244.11084), (0.0, 0.0, 1.0),
)
REAL275_IMAGE_HW: tuple[int, int] = (480, 640)
#: The voxel generator's rendering: focal length 70 px at 64 px image size.
RENDER_FOCAL = 70.0
RENDER_SIZE = 64
CROP_MARGIN = 30


@dataclass(frozen=True)
class CropInfo:
    """Where a crop came from.

    Convention: ``box`` (y1, x1, y2, x2) pixels as given (exclusive ends); ``side`` = s_c, the side
    of the white-padded square in source pixels; ``pad`` = (left, right, top, bottom) pixels;
    ``crop_hw`` = (h, w) of the cut-out; ``size`` = output side; ``image_hw`` = source (H, W).
    """

    box: tuple[int, int, int, int]
    side: int
    pad: tuple[int, int, int, int]
    crop_hw: tuple[int, int]
    size: int
    image_hw: tuple[int, int]

    @property
    def center_xy(self) -> tuple[float, float]:
        """Box centre (u, v) in pixels, as the reference uses it."""
        y1, x1, y2, x2 = self.box
        return (x1 + x2) / 2, (y1 + y2) / 2


def _check_image(image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array (H, W, 3) uint8 RGB, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ImageError(
            f"image must be (H, W, 3) RGB, got shape {image.shape}; convert grey or RGBA images to RGB first "
            "(e.g. cv2.cvtColor(img, cv2.COLOR_BGRA2RGB))"
        )
    if image.dtype != np.uint8:
        raise ImageError(f"image must be uint8 (0..255), got {image.dtype}; convert with (img * 255).astype(np.uint8)")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ImageError(f"image is empty: shape {image.shape}")


def box_from_mask(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight (y1, x1, y2, x2) box of a boolean mask, exclusive ends (NOCS ``extract_bboxes``)."""
    rows = np.where(mask.any(axis=1))[0]
    cols = np.where(mask.any(axis=0))[0]
    if len(rows) == 0:
        raise ImageError("mask is empty (no pixel set); pass the object's mask or a box instead")
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


def crop_object(image: np.ndarray, mask: np.ndarray | None = None,
                box: Sequence[int] | None = None, size: int = RENDER_SIZE,
                margin: int = CROP_MARGIN) -> tuple[Tensor, CropInfo]:
    """Cut the object out of ``image`` the way the reference code prepares its targets.

    ``image`` (H, W, 3) uint8 RGB; ``mask`` (H, W) bool (non-zero = object) or None; ``box``
    (y1, x1, y2, x2) or None (then the mask's tight box; with neither, the whole image).
    Returns the crop (3, size, size) float32 RGB in [-1, 1] and its :class:`CropInfo`.
    """
    _check_image(image)
    height, width = image.shape[:2]
    if not isinstance(size, int) or size <= 0:
        raise InvalidInputError(f"size must be a positive int (the generator's image size), got {size!r}")
    img = image
    if mask is not None:
        mask = np.asarray(mask)
        if mask.ndim == 3 and mask.shape[2] == 1:
            mask = mask[:, :, 0]
        if mask.shape != (height, width):
            raise ImageError(
                f"mask shape {mask.shape} does not match the image's (H, W) = {(height, width)}; "
                "pass the mask of this image (resize it with nearest-neighbour interpolation if needed)"
            )
        mask = mask != 0
        if not mask.any():
            raise ImageError("mask is empty (no pixel set); pass the object's mask or a box instead")
        img = image.copy()
        img[~mask] = 255
    if box is None:
        box_t = box_from_mask(mask) if mask is not None else (0, 0, height, width)
    else:
        if len(box) != 4:
            raise ImageError(f"box must be (y1, x1, y2, x2), got {box!r}")
        box_t = tuple(int(round(float(v))) for v in box)  # type: ignore[assignment]
    y1, x1, y2, x2 = box_t
    cy1, cx1, cy2, cx2 = max(y1, 0), max(x1, 0), min(y2, height), min(x2, width)
    if cy2 <= cy1 or cx2 <= cx1:
        raise ImageError(
            f"box (y1, x1, y2, x2) = {box_t} is empty or outside the {height}x{width} image; "
            "boxes are (y1, x1, y2, x2) pixels with y2 > y1 and x2 > x1"
        )
    cut = img[cy1:cy2, cx1:cx2]
    h, w = cut.shape[:2]
    side = max(h, w) + margin
    pad = ((side - w) // 2, (side - w) - (side - w) // 2, (side - h) // 2, (side - h) - (side - h) // 2)
    t = uint8_to_signed(torch.from_numpy(np.ascontiguousarray(cut)).permute(2, 0, 1).unsqueeze(0))
    t = F.pad(t, list(pad), value=1.0)
    t = F.interpolate(t, size=(size, size), mode="bilinear", align_corners=False)
    info = CropInfo(box=(y1, x1, y2, x2), side=side, pad=pad, crop_hw=(h, w), size=size, image_hw=(height, width))
    return t[0], info


def _as_batch(values: float | Sequence[float] | Tensor, batch: int, ref: Tensor, what: str) -> Tensor:
    t = torch.as_tensor(values, dtype=ref.dtype, device=ref.device)
    if t.ndim == 0:
        return t.expand(batch)
    if t.shape != (batch,):
        raise InvalidInputError(f"{what} must be a scalar or have shape ({batch},), got {tuple(t.shape)}")
    return t


def crop_state_to_camera_pose(state: NavState, crop_info: CropInfo | Sequence[CropInfo],
                         intrinsics: Sequence[Sequence[float]] | np.ndarray | Tensor,
                         mean_scale: float | Sequence[float] | Tensor,
                         render_focal: float = RENDER_FOCAL,
                         render_size: int = RENDER_SIZE) -> tuple[Tensor, Tensor]:
    """Camera-frame pose (R (B, 3, 3), t (B, 3) metres) of final states on their crops.

    ``crop_info``: one CropInfo for the whole batch or one per sample; ``intrinsics`` (3, 3)
    pixels; ``mean_scale``: the category's mean object size (metres), scalar or (B,).
    Convention: see the module docstring (exactly the reference's formulas); differentiable in the state.
    """
    b = state.batch_size
    ref = state.translation
    infos = [crop_info] * b if isinstance(crop_info, CropInfo) else list(crop_info)
    if len(infos) != b or not all(isinstance(c, CropInfo) for c in infos):
        raise InvalidInputError(f"crop_info must be one CropInfo or {b} of them (one per state), got {len(infos)}")
    k = torch.as_tensor(np.asarray(intrinsics, dtype=np.float64) if not isinstance(intrinsics, Tensor) else intrinsics,
                        dtype=ref.dtype, device=ref.device)
    if k.shape != (3, 3):
        raise InvalidInputError(f"intrinsics must be a (3, 3) matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {tuple(k.shape)}")
    scale = _as_batch(mean_scale, b, ref, "mean_scale")
    if not bool((scale > 0).all()):
        raise InvalidInputError(f"mean_scale must be positive (metres), got {scale.tolist()}")
    side = torch.tensor([c.side for c in infos], dtype=ref.dtype, device=ref.device)
    cu = torch.tensor([c.center_xy[0] for c in infos], dtype=ref.dtype, device=ref.device)
    cv = torch.tensor([c.center_xy[1] for c in infos], dtype=ref.dtype, device=ref.device)
    tx, ty, s = ref.unbind(1)
    if not bool((s > 0).all()):
        raise InvalidInputError(f"state scale s must be positive, got {s.tolist()}")
    angle = state.rotation[:, 2].to(ref.dtype)
    cos, sin = torch.cos(angle), torch.sin(angle)
    # M^-1[:2, 2] = -R2(a)^T (tx, ty) for M = s [[R2(a), t], [0, 1/s]]
    inv_x = -(cos * tx + sin * ty)
    inv_y = -(-sin * tx + cos * ty)
    u = cu + inv_x * side / 2
    v = cv + inv_y * side / 2
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    z = render_size * s / side * (fx + fy) / 2 / render_focal * scale
    x = (u - cx) / fx * z
    y = (v - cy) / fy * z
    rotation = state_rotation_matrix(state.rotation.to(ref.dtype))
    return rotation, torch.stack([x, y, z], dim=1)


def pose_matrix(rotation: Tensor, translation: Tensor) -> Tensor:
    """(B, 4, 4) ``[[R, t], [0, 0, 0, 1]]`` from R (B, 3, 3) and t (B, 3) (NOCS RT layout, no scale)."""
    if rotation.ndim != 3 or rotation.shape[1:] != (3, 3) or translation.shape != (rotation.shape[0], 3):
        raise InvalidInputError(
            f"pose_matrix expects R (B, 3, 3) and t (B, 3), got {tuple(rotation.shape)} and {tuple(translation.shape)}")
    return Rt_to_matrix4x4(rotation, translation[:, :, None])
