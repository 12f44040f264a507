"""Files and images, written and read one way for the core and every plugin.

* Atomic writes: :func:`atomic_path` yields a temporary sibling of the destination; when the block
  ends without error the temporary file is moved onto the destination with ``os.replace`` (atomic on
  one file system), otherwise it is removed. A reader never sees a half-written file, and an
  interrupted write leaves the old file in place. :func:`atomic_write_bytes`, :func:`atomic_write_text`,
  :func:`atomic_write_json` and :func:`atomic_torch_save` are the usual cases.
* Image files: :func:`read_image` decodes with OpenCV and returns RGB(A) channel order; :func:`encode_png`
  is the inverse for PNG.
* Pixel values: :func:`uint8_to_signed` / :func:`signed_to_uint8` convert between 8-bit images and the
  float range the core works in; :func:`image_to_tensor` adds the channel move and the composite of an
  alpha channel on white.

Convention: temporary files are named ``.<name>.<random>.tmp`` in the destination's folder. Float images
are RGB in [-1, 1]: ``x = u / 127.5 - 1`` for an 8-bit value ``u`` (bit-identical to ``u / 255 * 2 - 1``),
and back ``u = round((clamp(x, -1, 1) + 1) * 127.5)`` (round half to even). Decoded images are uint8:
(H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA; 16-bit files are scaled to 8 bits.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator, Literal

import numpy as np
import torch
from torch import Tensor

from navpose_core.errors import ImageError, NavposeError

ImageMode = Literal["unchanged", "rgb", "rgba", "gray"]
IMAGE_MODES: tuple[str, ...] = ("unchanged", "rgb", "rgba", "gray")


# ------------------------------------------------------------------------------------------- writing
@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], error: type[NavposeError] | None = None,
                fsync: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` when the block succeeds.

    The parent folder is created; the file gets ordinary permissions (``0o666`` less the umask, not
    ``mkstemp``'s ``0o600``); ``fsync`` flushes it to disk before the move (for checkpoints). With
    ``error``, an ``OSError`` (full disk, no permission) is raised as ``error`` with a message naming the
    path and the fix; without, it propagates unchanged.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        tmp = Path(name)
        try:
            yield tmp
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
            if fsync:
                with open(tmp, "rb") as fh:
                    os.fsync(fh.fileno())
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
    except OSError as exc:
        if error is None:
            raise
        raise error(
            f"cannot write {path}: {exc.strerror or exc}; check free disk space and write permission of {path.parent}"
        ) from exc


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, error: type[NavposeError] | None = None) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path, error) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str, error: type[NavposeError] | None = None) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"), error)


def atomic_write_json(path: str | os.PathLike[str], obj: Any, error: type[NavposeError] | None = None,
                      **dumps: Any) -> None:
    """Write ``obj`` as JSON (default: indent 2, sorted keys; ``dumps`` overrides) plus a newline, atomically."""
    options: dict[str, Any] = {"indent": 2, "sort_keys": True}
    options.update(dumps)
    atomic_write_text(path, json.dumps(obj, **options) + "\n", error)


def atomic_torch_save(obj: Any, path: str | os.PathLike[str], error: type[NavposeError] | None = None) -> None:
    """``torch.save(obj)`` to ``path`` atomically and flushed to disk (checkpoints are never left half-written)."""
    with atomic_path(path, error, fsync=True) as tmp:
        torch.save(obj, tmp)


# ------------------------------------------------------------------------------------------- images
def encode_png(image: np.ndarray) -> bytes:
    """uint8 (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA -> PNG bytes (OpenCV's BGR(A) order handled here)."""
    import cv2

    if image.dtype != np.uint8:
        raise ImageError(f"PNG images must be uint8, got {image.dtype}; scale to 0..255 first")
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA)
    elif image.ndim != 2:
        raise ImageError(f"PNG images must be (H, W), (H, W, 3) or (H, W, 4), got {image.shape}")
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ImageError(f"OpenCV could not encode an image of shape {image.shape} as PNG")
    return buf.tobytes()


def read_image(path: str | os.PathLike[str], mode: ImageMode = "unchanged", hint: str = "") -> np.ndarray:
    """Decode an image file into uint8 RGB(A) channel order.

    ``mode``: ``unchanged`` (grey, RGB or RGBA as stored), ``rgb`` (grey expanded, alpha composited on
    white), ``rgba`` (grey and RGB get an opaque alpha), ``gray`` (one channel: the first channel of a
    colour file). ``hint`` is appended to the error messages (e.g. what to check in a dataset).
    Raises :class:`ImageError` for a missing, unreadable or undecodable file.
    """
    import cv2

    if mode not in IMAGE_MODES:
        raise ImageError(f"image mode must be one of {IMAGE_MODES}, got {mode!r}")
    p = Path(path)
    tail = f"; {hint}" if hint else ""
    if p.is_dir():
        raise ImageError(f"{p} is a directory; give an image file{tail}")
    try:
        data = np.frombuffer(p.read_bytes(), dtype=np.uint8)
    except OSError as exc:
        reason = "does not exist" if not p.exists() else (exc.strerror or str(exc))
        raise ImageError(f"cannot read image {p}: {reason}{tail}") from exc
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise ImageError(f"{p} cannot be decoded (not an image, or a format OpenCV cannot read){tail}")
    if image.dtype != np.uint8:
        image = (image.astype(np.float32) / np.iinfo(image.dtype).max * 255.0).round().astype(np.uint8)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    if mode == "gray":
        return image if image.ndim == 2 else np.ascontiguousarray(image[..., 0])
    if mode == "unchanged":
        return image
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if mode == "rgba":
        if image.shape[2] == 3:
            image = np.concatenate([image, np.full(image.shape[:2] + (1,), 255, np.uint8)], axis=2)
        return image
    if image.shape[2] == 4:
        alpha = image[..., 3:4].astype(np.float32) / 255.0
        image = (image[..., :3].astype(np.float32) * alpha + 255.0 * (1.0 - alpha)).round().astype(np.uint8)
    return image


# ------------------------------------------------------------------------------------- pixel values
def uint8_to_signed(images: Tensor, dtype: torch.dtype = torch.float32) -> Tensor:
    """8-bit values (any shape) -> float in [-1, 1] (see the module convention)."""
    return images.to(dtype) / 127.5 - 1.0


def signed_to_uint8(images: Tensor) -> Tensor:
    """Float images in [-1, 1] (any shape; clamped) -> uint8 (see the module convention)."""
    return ((images.clamp(-1.0, 1.0) + 1.0) * 127.5).round().to(torch.uint8)


def image_to_tensor(image: np.ndarray) -> Tensor:
    """uint8 RGB(A) (H, W, 3|4) -> (3, H, W) float32 RGB in [-1, 1], an alpha channel composited on white."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ImageError(f"expected a uint8 (H, W, 3|4) RGB(A) image, got {image.dtype} {image.shape}")
    rgb = image[..., :3].astype(np.float32) / 255.0
    if image.shape[-1] == 4:
        a = image[..., 3:4].astype(np.float32) / 255.0
        rgb = rgb * a + (1.0 - a)
    return torch.from_numpy(rgb).permute(2, 0, 1).contiguous() * 2.0 - 1.0


def tensor_to_image(image: Tensor) -> np.ndarray:
    """(3, H, W) float RGB in [-1, 1] -> (H, W, 3) uint8 RGB, for writing or display."""
    if image.ndim != 3 or image.shape[0] != 3:
        raise ImageError(f"expected a (3, H, W) image, got {tuple(image.shape)}")
    return np.ascontiguousarray(signed_to_uint8(image.detach().cpu()).permute(1, 2, 0).numpy())
