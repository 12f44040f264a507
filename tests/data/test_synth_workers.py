"""``synthesize(..., workers=N)`` / ``navpose data synth --workers N``: the same bytes as one worker, resumable."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from navpose_core.commands.data import main
from navpose_core.data.format import COMPLETE, DatasetWriter, read_dataset
from navpose_core.data.synth import SynthConfig, build_meta, synthesize
from navpose_core.errors import DatasetError, InvalidInputError

TINY = dict(category="mug", instances=6, views=4, size=32, seed=3, purpose="navigation", supersample=1)
# the killed run: big enough that it cannot finish between its first finished instance and the kill
KILLED = dict(category="bowl", instances=8, views=40, size=32, seed=1, purpose="navigation", supersample=1)


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_bad_worker_counts(tmp_path: Path, capsys) -> None:
    for bad in (0, -2, 1.5, True):
        with pytest.raises(InvalidInputError, match="--workers .* must be an integer >= 1"):
            synthesize(SynthConfig(out=tmp_path / "x", **TINY), progress=False, workers=bad)  # type: ignore[arg-type]
    assert not (tmp_path / "x").exists()  # refused before anything is written
    assert main(["synth", "--category", "mug", "--out", str(tmp_path / "y"), "--workers", "0", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --workers 0 must be an integer >= 1") and err.count("\n") == 1


@pytest.mark.slow
def test_two_workers_write_the_same_bytes_as_one(tmp_path: Path) -> None:
    one = synthesize(SynthConfig(out=tmp_path / "one", **TINY), progress=False, workers=1)
    two = synthesize(SynthConfig(out=tmp_path / "two", **TINY), progress=False, workers=2)
    a, b = _digest(one), _digest(two)
    assert len(a) == 1 + 1 + 1 + 2 * 6 * 4  # meta, records, COMPLETE, images and masks
    assert a == b
    meta = (two / "meta.json").read_text()
    assert "workers" not in meta  # the worker count is not part of the dataset
    # the same command again on a complete folder is a no-op under any worker count
    assert _digest(synthesize(SynthConfig(out=tmp_path / "two", **TINY), progress=False, workers=3)) == a


@pytest.mark.slow
def test_a_failing_worker_stops_the_run_with_its_error_and_the_run_resumes(tmp_path: Path) -> None:
    config = SynthConfig(out=tmp_path / "ds", **TINY)
    DatasetWriter(config.out, build_meta(config))  # the folder as a first run leaves it (meta, sub-folders)
    blocker = config.out / "images" / "00004_00002.png"
    blocker.mkdir()  # instance 4's third image cannot be written
    with pytest.raises(DatasetError, match="00004_00002.png"):
        synthesize(config, progress=False, workers=2)
    assert not (config.out / COMPLETE).exists()
    assert "00004.jsonl" not in {p.name for p in (config.out / "parts").iterdir()}
    assert not list(config.out.rglob("*.tmp"))
    blocker.rmdir()
    synthesize(config, progress=False, workers=1)  # resumes under another worker count
    reference = synthesize(SynthConfig(out=tmp_path / "ref", **TINY), progress=False, workers=1)
    assert _digest(config.out) == _digest(reference)


@pytest.mark.slow
def test_a_killed_multi_worker_run_resumes_to_the_same_dataset(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    args = ["--category", KILLED["category"], "--instances", str(KILLED["instances"]), "--views",
            str(KILLED["views"]), "--size", str(KILLED["size"]), "--seed", str(KILLED["seed"]), "--purpose",
            "navigation", "--supersample", "1", "--out", str(out)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "navpose_core.commands.data", "synth", *args, "--workers", "2",
                             "--quiet"], env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        while not (out / "parts").is_dir() or not any((out / "parts").glob("*.jsonl")):
            assert proc.poll() is None, f"the run ended before it was killed: {proc.stderr.read().decode()}"
            assert time.monotonic() < deadline, "no instance finished within 240 s"
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the run and its workers (their own session), at once
        proc.wait()
    finished = {p.name for p in (out / "parts").glob("*.jsonl")}
    assert not (out / COMPLETE).exists() and 1 <= len(finished) < KILLED["instances"]
    with pytest.raises(DatasetError, match="unfinished"):
        read_dataset(out)
    config = SynthConfig(out=out, **KILLED)
    synthesize(config, progress=False, workers=1)  # resume; instances finished by the workers are kept
    reference = synthesize(SynthConfig(out=tmp_path / "ref", **KILLED), progress=False, workers=1)
    assert _digest(out) == _digest(reference)
