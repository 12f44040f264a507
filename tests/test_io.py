"""navpose_core.io: atomic writes, image files and pixel conversions (the one copy the core and plugins use)."""

from __future__ import annotations

import errno
import json
import os
import stat
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from navpose_core import io as navpose_io
from navpose_core.errors import DatasetError, ImageError
from navpose_core.io import (
    atomic_path,
    atomic_torch_save,
    atomic_write_json,
    atomic_write_text,
    encode_png,
    image_to_tensor,
    read_image,
    signed_to_uint8,
    tensor_to_image,
    uint8_to_signed,
)


def test_atomic_write_replaces_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "a.json"
    atomic_write_json(path, {"b": 1, "a": 2})
    assert json.loads(path.read_text()) == {"a": 2, "b": 1} and path.read_text().endswith("\n")
    atomic_write_text(path, "new")
    assert path.read_text() == "new"
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.json"]
    mode = stat.S_IMODE(path.stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask  # ordinary permissions, not mkstemp's 0600


def test_a_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "keep.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_os_errors_become_the_callers_error_with_the_fix(tmp_path: Path, monkeypatch) -> None:
    def full_disk(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(navpose_io.os, "replace", full_disk)
    with pytest.raises(DatasetError, match=r"cannot write .*x\.txt: No space left on device; check free disk space"):
        atomic_write_text(tmp_path / "x.txt", "data", DatasetError)
    with pytest.raises(OSError):
        atomic_write_text(tmp_path / "y.txt", "data")
    assert not list(tmp_path.iterdir())


def test_atomic_torch_save_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    atomic_torch_save({"w": torch.arange(3)}, path)
    assert torch.equal(torch.load(path, weights_only=True)["w"], torch.arange(3))


def _write(path: Path, bgr: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), bgr)
    return path


def test_read_image_modes(tmp_path: Path) -> None:
    rgba = np.zeros((4, 5, 4), np.uint8)
    rgba[..., 0], rgba[..., 1], rgba[..., 2] = 200, 100, 50
    rgba[:, :2, 3] = 255  # left: opaque; right: transparent
    rgba[:, 2, 3] = 128
    path = tmp_path / "a.png"
    path.write_bytes(encode_png(rgba))
    np.testing.assert_array_equal(read_image(path), rgba)
    np.testing.assert_array_equal(read_image(path, "rgba"), rgba)
    rgb = read_image(path, "rgb")
    assert rgb.shape == (4, 5, 3)
    np.testing.assert_array_equal(rgb[0, 0], [200, 100, 50])
    np.testing.assert_array_equal(rgb[0, 4], [255, 255, 255])  # composited on white
    np.testing.assert_array_equal(rgb[0, 2], np.round(np.array([200, 100, 50]) * 128 / 255 + 255 * 127 / 255))
    np.testing.assert_array_equal(read_image(path, "gray"), rgba[..., 0])
    grey = _write(tmp_path / "g.png", np.full((3, 3), 7, np.uint8))
    assert read_image(grey).shape == (3, 3) and read_image(grey, "rgb").shape == (3, 3, 3)
    np.testing.assert_array_equal(read_image(grey, "rgba")[..., 3], 255)
    deep = _write(tmp_path / "d.png", np.full((2, 2, 3), 65535, np.uint16))
    assert read_image(deep).dtype == np.uint8 and int(read_image(deep).max()) == 255


def test_read_image_errors_name_the_file_and_the_fix(tmp_path: Path) -> None:
    with pytest.raises(ImageError, match=r"cannot read image .*missing\.png: does not exist; check the folder"):
        read_image(tmp_path / "missing.png", hint="check the folder")
    with pytest.raises(ImageError, match="is a directory; give an image file"):
        read_image(tmp_path)
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(ImageError, match=r"bad\.png cannot be decoded"):
        read_image(tmp_path / "bad.png")
    with pytest.raises(ImageError, match="image mode must be one of"):
        read_image(tmp_path / "bad.png", "cmyk")  # type: ignore[arg-type]


def test_pixel_conversions_are_exact_inverses_on_8_bit_values() -> None:
    u = torch.arange(256, dtype=torch.uint8)
    x = uint8_to_signed(u)
    assert float(x[0]) == -1.0 and float(x[-1]) == 1.0
    assert torch.equal(x, u.float() / 255 * 2 - 1)  # bit-identical to the other spelling
    assert torch.equal(signed_to_uint8(x), u)
    assert signed_to_uint8(torch.tensor([-3.0, 3.0])).tolist() == [0, 255]  # clamped
    image = torch.rand(3, 4, 5) * 2 - 1
    out = tensor_to_image(image)
    assert out.shape == (4, 5, 3) and out.dtype == np.uint8
    assert (uint8_to_signed(torch.from_numpy(out)).permute(2, 0, 1) - image).abs().max() <= 0.5 / 127.5 + 1e-6


def test_image_to_tensor_composites_alpha_on_white() -> None:
    rgba = np.zeros((2, 2, 4), np.uint8)
    rgba[0, 0] = (255, 0, 0, 255)
    t = image_to_tensor(rgba)
    assert t.shape == (3, 2, 2) and t.dtype == torch.float32
    assert t[:, 0, 0].tolist() == [1.0, -1.0, -1.0] and t[:, 1, 1].tolist() == [1.0, 1.0, 1.0]
    with pytest.raises(ImageError, match=r"uint8 \(H, W, 3\|4\)"):
        image_to_tensor(np.zeros((2, 2), np.uint8))
