"""The restricted unpickler refuses code and reads numpy-array dicts."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from navpose_core.errors import DatasetError, UnsafeFileError
from navpose_core.safe_pickle import safe_load, safe_loads


class _Evil:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused_without_running(tmp_path: Path):
    marker = tmp_path / "pwned"
    path = tmp_path / "results_evil.pkl"
    path.write_bytes(pickle.dumps({"pred_scores": np.ones(2), "x": _Evil(marker)}, protocol=4))
    with pytest.raises(UnsafeFileError) as info:
        safe_load(path)
    msg = str(info.value)
    assert "results_evil.pkl" in msg and "system" in msg
    assert not marker.exists()
    # the same payload does run under plain pickle (so the test can fail)
    pickle.loads(path.read_bytes())
    assert marker.exists()


@pytest.mark.parametrize("payload", [
    pickle.dumps(__import__("builtins").eval, protocol=2),
    b"cbuiltins\nexec\n(S'open(\"/tmp/x\",\"w\")'\ntR.",
])
def test_other_globals_refused(payload: bytes):
    with pytest.raises(UnsafeFileError, match="refused"):
        safe_loads(payload, "f.pkl")


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_numpy_dicts_round_trip(tmp_path: Path, protocol: int):
    rec = {"a": np.arange(6, dtype=np.int32).reshape(2, 3), "b": np.float32(1.5), "c": [1, 2.0, "s", None, True],
           "d": (b"xy", {"k": np.zeros((0, 4, 4))}), "e": np.array([0.1], dtype=np.float64)}
    path = tmp_path / "r.pkl"
    path.write_bytes(pickle.dumps(rec, protocol=protocol))
    out = safe_load(path)
    np.testing.assert_array_equal(out["a"], rec["a"])
    assert out["a"].dtype == np.int32 and out["b"] == np.float32(1.5)
    assert out["c"] == rec["c"] and out["d"][0] == b"xy" and out["d"][1]["k"].shape == (0, 4, 4)


def test_corrupt_truncated_missing(tmp_path: Path):
    good = pickle.dumps({"a": np.arange(100)}, protocol=4)
    p = tmp_path / "trunc.pkl"
    p.write_bytes(good[: len(good) // 2])
    with pytest.raises(DatasetError, match="trunc.pkl"):
        safe_load(p)
    q = tmp_path / "garbage.pkl"
    q.write_bytes(b"\x00not a pickle at all")
    with pytest.raises(DatasetError, match="garbage.pkl"):
        safe_load(q)
    with pytest.raises(DatasetError, match="not found"):
        safe_load(tmp_path / "nope.pkl")
