"""The plugin registry against real package metadata (npe2's technique).

``tests/plugin_fixtures/site/`` holds committed fake distributions (``*.dist-info/`` with METADATA
and entry_points.txt) and their modules; putting that folder on ``sys.path`` (in-process) or
``PYTHONPATH`` (subprocess) makes ``importlib.metadata`` discover them exactly like installed
plugins, with no pip install:

* ``navpose-fake-good``: generator ``fakegood`` (conforming), policy ``fakepolicy`` (conforming), policy
  ``fakeplain`` (a plain class with ``act``: not runnable by the commands), generator ``twin``;
* ``navpose-fake-broken``: generator ``broken`` whose module raises ImportError on import;
* ``navpose-fake-badsig``: generator ``badsig`` with ``render(rotation, translation, z)``;
* ``navpose-fake-twin``: generator ``twin`` again, from another distribution (a name conflict).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from navpose_core.commands.main import main
from navpose_core.errors import PluginError
from navpose_core.registry import discover, load_plugin, resolve

SITE = Path(__file__).resolve().parent / "plugin_fixtures" / "site"
FAKE_MODULES = ("navpose_fake_good", "navpose_fake_broken", "navpose_fake_badsig", "navpose_fake_twin")
FAKE_NAMES = {"fakegood": "navpose-fake-good", "broken": "navpose-fake-broken", "badsig": "navpose-fake-badsig",
              "fakepolicy": "navpose-fake-good", "fakeplain": "navpose-fake-good"}
# plugins of this repository, shown by `plugins list` whenever their distribution is installed
REAL = {"voxel": "navpose-generator-voxel", "graf": "navpose-generator-graf", "sac": "navpose-policy-sac",
        "gd": "navpose", "bc": "navpose", "dagger": "navpose"}


def _installed(dist: str) -> bool:
    try:
        metadata.distribution(dist)
    except metadata.PackageNotFoundError:
        return False
    return True


@pytest.fixture
def fake_site(monkeypatch: pytest.MonkeyPatch):
    """The fake distributions on sys.path; their modules are forgotten afterwards."""
    monkeypatch.syspath_prepend(str(SITE))
    yield SITE
    for name in FAKE_MODULES:
        sys.modules.pop(name, None)


@pytest.fixture
def restore_determinism():
    """LightningCLI's ``deterministic: warn`` is process-global: give other tests their setting back."""
    import torch

    enabled, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    yield
    torch.use_deterministic_algorithms(enabled, warn_only=warn_only)


def _env_with_site() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SITE), *filter(None, [env.get("PYTHONPATH")])])
    return env


# ------------------------------------------------------------------------------ discovery (metadata)
def test_discover_reads_the_fake_distributions_without_importing_them(fake_site):
    registry = discover()
    by_name = {(p.name, p.distribution): p for p in registry.plugins}
    for name, dist in FAKE_NAMES.items():
        assert (name, dist) in by_name, f"{name} from {dist} not discovered"
    assert by_name[("broken", "navpose-fake-broken")].version == "0.1.0"
    assert by_name[("fakegood", "navpose-fake-good")].class_path == "navpose_fake_good.FakeGoodGenerator"
    assert by_name[("fakepolicy", "navpose-fake-good")].kind == "policy"
    assert {d for (n, d) in by_name if n == "twin"} == {"navpose-fake-good", "navpose-fake-twin"}
    assert not any(m in sys.modules for m in FAKE_MODULES), "discovery must read metadata only"


def test_resolving_a_broken_plugin_never_imports_it(fake_site):
    assert resolve("generator", "broken") == "navpose_fake_broken.BrokenGenerator"
    assert "navpose_fake_broken" not in sys.modules
    with pytest.raises(PluginError, match=r"'broken'.*failed to import: ImportError: navpose_fake_broken needs"):
        load_plugin("generator", "broken")


def test_plugins_list_shows_fakes_and_installed_plugins(fake_site, capsys):
    assert main(["plugins", "list"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines()[1:] if line.strip()]
    listed = {(r[0], r[2]) for r in rows}
    for name, dist in FAKE_NAMES.items():
        assert (name, dist) in listed, out
    for name, dist in REAL.items():
        if _installed(dist):
            assert (name, dist) in listed, f"installed plugin {name} ({dist}) missing from:\n{out}"
    twins = [line for line in out.splitlines() if line.startswith("twin ")]
    assert len(twins) == 2 and all(line.endswith("(DUPLICATE)") for line in twins), out
    assert not any(line.endswith("(DUPLICATE)") for line in out.splitlines() if not line.startswith("twin "))


def test_plugins_list_does_not_import_torch_or_any_plugin():
    code = ("import sys; from navpose_core.commands.main import main; main(['plugins','list']); "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            f"assert not [m for m in {FAKE_MODULES!r} if m in sys.modules], 'a plugin was imported'")
    proc = subprocess.run([sys.executable, "-c", code], env=_env_with_site(), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "broken" in proc.stdout and "fakegood" in proc.stdout


# ---------------------------------------------------------------------------------- plugins check
def test_check_broken_plugin_reports_the_import_error(fake_site, capsys):
    assert main(["plugins", "check", "broken"]) == 1
    out = capsys.readouterr().out
    assert out.startswith("BROKEN") and "navpose-fake-broken" in out
    assert "import failed: ImportError: navpose_fake_broken needs libfakegpu>=9" in out


def test_check_reports_the_wrong_render_signature(fake_site, capsys):
    assert main(["plugins", "check", "badsig"]) == 1
    out = capsys.readouterr().out
    assert out.startswith("BROKEN")
    assert "render must take parameters (state), found (rotation, translation, z)" in out


def test_check_passes_the_good_generator_and_policy(fake_site, capsys):
    assert main(["plugins", "check", "fakegood"]) == 0
    assert main(["plugins", "check", "fakepolicy", "--kind", "policy"]) == 0
    out = capsys.readouterr().out
    assert out.count("OK ") == 2 and "BROKEN" not in out
    assert "category=fakegood latent_dim=2 image_size=16" in out


def test_check_fails_a_policy_that_fit_refuses(fake_site, capsys, tmp_path):
    """One contract: the plain class `plugins check` used to pass is the one `navpose fit` refuses."""
    assert main(["plugins", "check", "fakeplain", "--kind", "policy"]) == 1
    out = capsys.readouterr().out
    assert out.startswith("BROKEN") and "is not a subclass of navpose_core.policies.base.NavPolicyModule" in out
    assert main(["test", "--generator", "fakegood", "--policy", "fakeplain",
                 "--trainer.default_root_dir", str(tmp_path)]) != 0
    assert not any(tmp_path.iterdir())


def test_a_plugin_of_another_contract_version_is_refused_when_loaded(fake_site, monkeypatch):
    import navpose_fake_good

    from navpose_core.registry import check_plugin

    monkeypatch.setattr(navpose_fake_good.FakeGoodGenerator, "NAVPOSE_CONTRACT_VERSION", 99, raising=False)
    with pytest.raises(PluginError, match=r"written for navpose plugin contract version 99, this navpose "
                                          r"implements version 1"):
        load_plugin("generator", "fakegood")
    info = next(p for p in discover().plugins if p.name == "fakegood")
    result = check_plugin(info)
    assert not result.ok and "contract version 99" in result.problems[0]


def test_check_an_unknown_name_lists_the_installed_ones(fake_site, capsys):
    assert main(["plugins", "check", "nosuch"]) == 2
    err = capsys.readouterr().err
    assert "no installed plugin named 'nosuch'" in err and "fakegood" in err and "gd" in err


def test_duplicate_name_is_reported_and_resolving_it_names_both_distributions(fake_site, capsys):
    assert main(["plugins", "check", "twin"]) == 1
    out = capsys.readouterr().out
    assert out.count("BROKEN") == 2
    assert "duplicate name 'twin': also registered by navpose-fake-twin" in out
    assert "duplicate name 'twin': also registered by navpose-fake-good" in out
    with pytest.raises(PluginError) as info:
        resolve("generator", "twin")
    message = str(info.value)
    assert "navpose-fake-good 1.0.0" in message and "navpose-fake-twin 0.3.0" in message
    assert "navpose_fake_good.FakeGoodGenerator or navpose_fake_twin.TwinGenerator" in message
    # the CLI turns it into a clear error, before LightningCLI is even imported
    assert main(["fit", "--generator", "twin", "--policy", "dagger"]) == 2
    assert "registered by several distributions" in capsys.readouterr().err


# ---------------------------------------------------------- a broken plugin never breaks other commands
def test_help_and_fit_help_work_with_the_broken_plugin_installed():
    script = (
        "import json, subprocess, sys\n"
        "out = {}\n"
        "for args in (['--help'], ['fit', '--help']):\n"
        "    p = subprocess.run([sys.executable, '-m', 'navpose_core', *args], capture_output=True, text=True)\n"
        "    out[' '.join(args)] = [p.returncode, p.stdout, p.stderr[-3000:]]\n"
        "print(json.dumps(out))\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], env=_env_with_site(), capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    rc, out, err = results["--help"]
    assert rc == 0 and "navpose <command>" in out, err
    rc, out, err = results["fit --help"]
    assert rc == 0, err
    assert "--model" in out and "--trainer" in out and "Traceback" not in err


def test_test_command_runs_a_good_plugin_beside_the_broken_one(fake_site, tmp_path, restore_determinism, capsys):
    rc = main(["test", "--generator", "fakegood", "--policy", "gd", "--policy.steps", "2", "--policy.loss", "l1",
               "--data.num_targets", "4", "--data.batch_size", "4", "--trainer.logger", "false",
               "--trainer.enable_progress_bar", "false", "--trainer.default_root_dir", str(tmp_path),
               "--model.report_dir", str(tmp_path / "report")])
    assert rc == 0
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["results"]["gd"]["fakegood"]["n"] == 4  # the fake generator's category, all 4 targets
    assert "navpose_fake_broken" not in sys.modules  # only the chosen plugin was imported
