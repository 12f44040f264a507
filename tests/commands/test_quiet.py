"""Lightning's notices that navpose's commands silence: the accelerator lines, the litlogger/litmodels tips, and
the filters reaching the processes that ``ddp_spawn`` starts (issue 19's leftovers)."""

from __future__ import annotations

import logging
import pickle
from collections.abc import Iterator
from contextlib import contextmanager

import lightning as L

from navpose_core.commands.common import quiet_lightning
from navpose_core.commands.lightning import NavposeConsole

NOISE = ("GPU available:", "TPU available:", "litlogger", "litmodels")


@contextmanager
def lightning_records() -> Iterator[list[str]]:
    """The messages of Lightning's loggers (lightning.pytorch.*, lightning.fabric.*) while the block runs."""
    seen: list[str] = []

    class _Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            seen.append(record.getMessage())

    handler = _Keep(level=logging.DEBUG)
    loggers = [logging.getLogger(n) for n in ("lightning.pytorch", "lightning.fabric")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.INFO)
    try:
        yield seen
    finally:
        for lg, level in zip(loggers, levels):
            lg.removeHandler(handler)
            lg.setLevel(level)


def _noise(messages: list[str]) -> list[str]:
    return [m for m in messages if any(n in m for n in NOISE)]


def _trainer(tmp_path) -> L.Trainer:
    return L.Trainer(accelerator="cpu", devices=1, default_root_dir=str(tmp_path), enable_progress_bar=False)


def test_trainer_notices_are_filtered_by_the_command_layer(tmp_path):
    with lightning_records() as plain:
        _trainer(tmp_path)
    assert any(m.startswith("GPU available:") for m in plain) and any("litlogger" in m for m in plain), plain
    with lightning_records() as quiet, quiet_lightning():
        _trainer(tmp_path)
    assert _noise(quiet) == []


def test_a_spawned_process_is_quiet_from_the_moment_it_unpickles_the_console_callback(tmp_path):
    """``ddp_spawn`` pickles the trainer with its callbacks; Lightning's litmodels tip comes before any hook."""
    console = pickle.loads(pickle.dumps(NavposeConsole()))  # what a spawned process receives
    try:
        with lightning_records() as seen:
            _trainer(tmp_path)
        assert _noise(seen) == []
    finally:
        console.teardown(None, None, "fit")  # type: ignore[arg-type]
    with lightning_records() as after:
        _trainer(tmp_path)
    assert _noise(after), "teardown leaves the process as it found it"


def test_ddp_notices_about_navposes_own_gathered_logs_are_filtered():
    """navpose logs test/* and val/* from records gathered on every rank; a plugin's own logs keep the warning."""
    import warnings

    ours = "It is recommended to use `self.log('test/AP_rot10_pct', ..., sync_dist=True)` when logging on epoch level"
    theirs = "It is recommended to use `self.log('train/loss', ..., sync_dist=True)` when logging on epoch level"
    with warnings.catch_warnings(record=True) as plain:
        warnings.simplefilter("always")
        warnings.warn(ours + " in distributed setting")
    assert len(plain) == 1
    with quiet_lightning(), warnings.catch_warnings(record=True) as seen:
        warnings.warn(ours + " in distributed setting")
        warnings.warn(theirs + " in distributed setting")
        warnings.warn("torch.distributed.nn.functional.all_gather is deprecated, use ...")
    assert [str(w.message) for w in seen] == [theirs + " in distributed setting"]
