"""Safe file writing for datasets: atomic replacement, PNG encoding, and errors that name the fix.

Convention: every file is written to a temporary sibling and moved into place with ``os.replace``,
so a reader never sees a half-written file; OS errors surface as :class:`DatasetError` naming the
path and the likely fix (free disk space, permissions).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from navpose_core.errors import DatasetError, ImageError


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
    except OSError as exc:
        raise DatasetError(
            f"cannot write {path}: {exc.strerror or exc}; check free disk space and write permission of {path.parent}"
        ) from exc


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def encode_png(image: np.ndarray) -> bytes:
    """uint8 (H, W), (H, W, 3) RGB or (H, W, 4) RGBA -> PNG bytes (cv2 stores BGR(A): converted here)."""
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


def read_png(path: Path) -> np.ndarray:
    """PNG -> uint8 (H, W) or RGB (H, W, 3) or RGBA (H, W, 4)."""
    try:
        data = np.frombuffer(Path(path).read_bytes(), dtype=np.uint8)
    except OSError as exc:
        raise DatasetError(f"cannot read image {path}: {exc.strerror or exc}; is the dataset complete?") from exc
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(f"{path} is not a decodable image; re-create the dataset or replace the file")
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    return image
