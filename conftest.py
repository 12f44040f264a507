"""Repository-wide pytest hooks: tests that need the shared fixtures say how to enable them.

Some tests read large reference files that are not part of the repository (``fixtures_dir()``:
``$NAVPOSE_FIXTURES``, else ``../shared/fixtures`` beside the checkout). Without them those tests
are skipped; every such skip reason names ``NAVPOSE_FIXTURES``, and the summary says how many were
skipped and what to set.
"""

from __future__ import annotations

import pytest

from navpose_core.testing.fixtures import FIXTURES_HINT, fixtures_dir, fixtures_skip

_skipped_for_fixtures: list[str] = []


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> object:
    outcome = yield
    report = outcome.get_result()
    if report.skipped and isinstance(report.longrepr, tuple) and len(report.longrepr) == 3:
        path, line, reason = report.longrepr
        if fixtures_skip(str(reason)):
            if FIXTURES_HINT not in reason:
                report.longrepr = (path, line, f"{reason}: {FIXTURES_HINT}")
            _skipped_for_fixtures.append(item.nodeid)


def pytest_report_header(config: pytest.Config) -> str:
    folder = fixtures_dir()
    state = "found" if folder.is_dir() else f"missing: the tests that need them are skipped ({FIXTURES_HINT})"
    return f"navpose shared fixtures: {folder} ({state})"


def pytest_terminal_summary(terminalreporter: object, exitstatus: int, config: pytest.Config) -> None:
    if _skipped_for_fixtures:
        terminalreporter.write_line(  # type: ignore[attr-defined]
            f"{len(_skipped_for_fixtures)} tests skipped because the shared fixtures were not found at "
            f"{fixtures_dir()}: {FIXTURES_HINT}", yellow=True)
