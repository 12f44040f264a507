"""Smoke test of the paper-figure experiments (experiments/*.py): every script's code path at toy size.

Runs each experiment's ``main`` on the core's TinyGenerator (16 px, z = 2) with one training round of a few
samples, a couple of targets and a handful of GD steps, into a temporary folder, and checks the JSON, Markdown
(with the command quoted) and PNG it writes. Held-out renders are 1 instance x 2 views at 16 px.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments import ablations, convergence, efficiency, robustness, summary, table1, train_policies  # noqa: E402


@pytest.fixture(scope="module")
def dirs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("experiments")
    return root / "cache", root / "results"


def _common(dirs: tuple[Path, Path]) -> list[str]:
    cache, results = dirs
    return ["--generator", "tiny", "--quick", "--rounds", "1", "--samples-per-round", "16", "--initial-samples", "16",
            "--passes", "1", "--targets", "2", "--sac-env-steps", "320",
            "--batch", "2", "--cache", str(cache), "--results", str(results)]


def _check(results: Path, name: str, png: bool = True) -> dict:
    data = json.loads((results / f"exp_{name}.json").read_text())
    md = (results / f"exp_{name}.md").read_text()
    assert f"`python experiments/{name}.py" in md and "--generator tiny" in md
    assert "## Paper findings" in md and "## Honest differences" in md
    if png:
        assert (results / f"exp_{name}.png").stat().st_size > 1000
    return data


CASES = [
    (convergence, "convergence", ["--angle-step", "90", "--gd-steps", "2", "--policies", "gd,bc,dagger,dagger+gd,sac"]),
    (ablations, "ablations", ["--heldout-instances", "1", "--heldout-views", "2"]),
    (robustness, "robustness", ["--strengths", "1.0", "--gd-steps", "2"]),  # with the RL (SAC) curve
    (efficiency, "efficiency", ["--gd-images", "1", "--multi-images", "1", "--gd-steps", "2"]),
    (table1, "table1", ["--gd32-targets", "1", "--gd-steps", "2", "--heldout-instances", "1", "--heldout-views", "2"]),
]


def test_train_policies_caches(dirs: tuple[Path, Path]) -> None:
    torch.set_num_threads(1)
    assert train_policies.main(_common(dirs) + ["--variants", "bc,dagger,bc_noz,dagger_aug"]) == 0
    assert len(list((dirs[0] / "policies").glob("*.pt"))) == 4


@pytest.mark.parametrize("module,name,extra", CASES, ids=[c[1] for c in CASES])
def test_experiment_runs(dirs: tuple[Path, Path], module, name: str, extra: list[str]) -> None:
    torch.set_num_threads(1)
    assert module.main(_common(dirs) + extra) == 0
    data = _check(dirs[1], name)
    assert data["command"].startswith(f"python experiments/{name}.py")
    if name == "convergence":
        assert data["angles_deg"] == [90, 180] and set(data["curves"]) == {"gd", "bc", "dagger", "dagger+gd", "sac"}
    if name == "table1":
        assert set(data["table"]) == {"simulator targets", "held-out renders"}
        # --name: the same run under another results name (out of summary.py's exp_table1* glob)
        assert module.main(_common(dirs) + extra + ["--name", "issue20_table1"]) == 0
        assert "![table1](exp_issue20_table1.png)" in (dirs[1] / "exp_issue20_table1.md").read_text()
        assert (dirs[1] / "exp_issue20_table1.png").exists() and not (dirs[1] / "exp_table1_issue20.json").exists()
        # GD-32 ran on the first target only: it is compared on that matched target only, never beside 2-target means
        assert "gd32" not in data["table"]["simulator targets"]
        assert data["table_matched"]["simulator targets"]["gd32"]["n"] == 1
        assert all(v["n"] == 1 for v in data["table_matched"]["simulator targets"].values())
        assert data["per_target"]["simulator targets"]["gd32"]["rot_err_deg"][0] == pytest.approx(
            data["table_matched"]["simulator targets"]["gd32"]["rot_err_median_deg"])
        for entry in data["table"]["simulator targets"].values():  # every AP with its interval
            lo, hi = entry["AP_rot30_ci95"]
            assert 0 <= lo <= entry["AP_rot30"] <= hi <= 100
        assert all("[" in f and "matched targets" in f for f in data["findings"] if "**held**" in f)
        # the RL columns: the SAC plugin trained for --sac-env-steps, and its GD hybrid
        assert {"sac", "sac+gd10"} <= set(data["table"]["held-out renders"])
        assert data["training"]["sac"]["env_steps"] == 320 and data["training"]["sac"]["updates"] > 0
        # the README's main table collects it
        assert summary.main(["--results", str(dirs[1])]) == 0
        rows = [line for line in (dirs[1] / "exp_summary.md").read_text().splitlines() if line.startswith("| mug |")]
        held = data["table"]["held-out renders"]["dagger+gd10"]["table1_mean_AP_rot"]
        assert len(rows) == 2 and f"{held:.1f}" in rows[1]
        # two categories: the mean of their APs carries a stratified bootstrap interval from the per-target records
        two = dirs[1].parent / "two_categories"
        two.mkdir(exist_ok=True)
        for name in ("exp_table1.json", "exp_table1_other.json"):
            (two / name).write_text((dirs[1] / "exp_table1.json").read_text())
        assert summary.main(["--results", str(two)]) == 0
        (mean_row,) = [line for line in (two / "exp_summary.md").read_text().splitlines()
                       if line.startswith("| **mean of 2** | held-out renders |")]
        assert f"{held:.1f} [" in mean_row
        # a category outside --mean-of (default: the voxel mug, laptop, bottle; the GRAF car is not) gets its rows
        # but stays out of the mean
        car = json.loads((dirs[1] / "exp_table1.json").read_text())
        car["heldout"]["category"] = "car"
        (two / "exp_table1_car.json").write_text(json.dumps(car))
        assert summary.main(["--results", str(two)]) == 0
        text = (two / "exp_summary.md").read_text()
        assert "| **mean of 2** | held-out renders |" in text and "| car | held-out renders |" in text
    if name == "robustness":
        assert "rl (sac)" in data["table"]
    if name == "efficiency":
        assert {"rl", "rl+gd10"} <= set(data["inference"]) and data["training"]["rl"]["env_steps"] == 320


def test_convergence_start_is_offset_goal() -> None:
    from navpose_core.state import NavState

    goals = NavState(torch.tensor([[0.1, 0.5, 0.2], [3.0, 0.4, 0.0]]), torch.tensor([[0.1, 0.0, 1.0]] * 2),
                     torch.ones(2, 2))
    starts = convergence.offset_starts(goals, 90.0)
    d = (starts.rotation[:, 0] - goals.rotation[:, 0] + torch.pi) % (2 * torch.pi) - torch.pi
    assert torch.allclose(d.abs(), torch.full((2,), torch.pi / 2), atol=1e-5) and d[0] * d[1] < 0
    assert torch.equal(starts.rotation[:, 1:], goals.rotation[:, 1:]) and torch.equal(starts.translation, goals.translation)
    assert torch.count_nonzero(starts.latent) == 0


def test_collapse_detector() -> None:
    from experiments import common

    same = torch.tensor([[0.5, 1.5, 0, 0, 0, 1.0]] * 5)
    spread = torch.tensor([[a, 0.3 + 0.2 * i, 0, 0, 0, 1.0] for i, a in enumerate([-3.0, -1.0, 0.0, 1.5, 3.0])])
    assert common.collapsed(same)[0] and not common.collapsed(spread)[0]


def test_result_name_suffixes_other_categories() -> None:
    """Every category gets its own results files; the default (mug) and the smoke-test generator keep the plain name."""
    from types import SimpleNamespace

    from experiments import common

    voxel = SimpleNamespace(generator="voxel", checkpoint="laptop")
    assert common.result_name(voxel, SimpleNamespace(category="laptop"), "table1") == "table1_laptop"
    assert common.result_name(voxel, SimpleNamespace(category="mug"), "table1") == "table1"
    assert common.result_name(SimpleNamespace(generator="tiny", checkpoint="mug"), object(), "table1") == "table1"


def test_training_does_not_depend_on_what_ran_before(tmp_path: Path) -> None:
    """The same variant and seed give the same weights whatever consumed the global RNG before (cached or freshly
    trained policies ahead of it), so a rerun from a fresh clone reproduces a cached run's training."""
    from experiments import common

    args = table1.build_parser().parse_args(_common((tmp_path / "cache", tmp_path / "results")) + ["--retrain"])
    args = common.resolve(args, table1.QUICK, table1.FULL)
    generator = common.load_generator(args)
    torch.manual_seed(0)
    first, _ = common.trained_policy(args, generator, "bc", log=False)
    torch.randn(1000)  # some other work in between
    second, _ = common.trained_policy(args, generator, "bc", log=False)
    for (name, a), b in zip(first.network.state_dict().items(), second.network.state_dict().values()):
        assert torch.equal(a, b), name


def test_findings_are_held_only_when_the_paired_interval_says_so() -> None:
    from experiments import common

    rng = np.random.default_rng(0)
    base = rng.random(120) < 0.4
    better = base | (rng.random(120) < 0.3)
    a = {"rot": torch.where(torch.from_numpy(better), 5.0, 90.0).double(), "trans": torch.zeros(120, dtype=torch.float64)}
    b = {"rot": torch.where(torch.from_numpy(base), 5.0, 90.0).double(), "trans": torch.zeros(120, dtype=torch.float64)}
    d = common.paired(a, b, "AP_rot10")
    assert d.difference == pytest.approx(better.mean() - base.mean()) and common.verdict(d) == "held"
    assert common.verdict(common.paired(b, a, "AP_rot10")) == "not held"
    assert common.verdict(common.paired(a, a, "AP_rot10")) == "not resolved"  # a zero difference holds nothing
    # a tie claim within 2 points: a slightly worse a is still "tied" when its interval stays above -2 points
    assert common.verdict(common.paired(a, a, "table1_mean_AP_rot"), margin=2.0) == "held"
    # a prefix: the costly policy's first targets are compared with the others' first targets only
    short = {"rot": a["rot"][:15], "trans": a["trans"][:15]}
    assert common.paired(short, b, "AP_rot10").n == 15
    assert common.verdict(common.paired({"rot": a["rot"][:4], "trans": a["trans"][:4]}, b, "AP_rot10")).startswith(
        "not resolved")  # too few matched targets
    s = common.summary({**a, "seconds_per_image": 0.0, "n": 120})
    lo, hi = s["AP_rot10_ci95"]
    assert lo < s["AP_rot10"] < hi and s["table1_mean_AP_rot"] == pytest.approx(
        np.mean([s["AP_rot10"], s["AP_rot30"], s["AP_rot60"]]))


def test_issue20_findings_pair_dagger_and_the_hybrid_with_gd32_on_its_targets() -> None:
    def res(hit: list[bool], cpu: float) -> dict:
        rot = torch.tensor([5.0 if h else 90.0 for h in hit], dtype=torch.float64)
        return {"rot": rot, "trans": torch.zeros(len(hit), dtype=torch.float64), "n": len(hit),
                "final": torch.zeros(len(hit), 6), "seconds_per_image": cpu, "cpu_seconds_per_image": cpu}

    gd32 = res([True] * 12, 5.0)
    raw = {"simulator targets": {"dagger": res([True] * 12 + [False] * 8, 0.01), "gd32": gd32},
           "held-out renders": {"dagger": res([False] * 24, 0.01), "dagger+gd10": res([True] * 24, 0.05),
                                "gd32": gd32}}
    out = table1.issue20_findings(raw)
    assert len(out) == 3
    # dagger's misses lie beyond GD-32's 12 targets: on the matched 12 it ties GD-32 (100.0 vs 100.0, held within 3)
    assert "100.0 vs 100.0" in out[0] and "on 12 matched targets -> **held**" in out[0] and "1/500" in out[0]
    assert "(<= 1/100: met)" in out[0]
    assert out[1].startswith("[held-out renders] issue 20 target, dagger >= GD-32 - 5") and "**not held**" in out[1]
    assert "dagger+gd10 - gd32 +0.0 points" in out[2] and "**not resolved**" in out[2]  # a tie is not ">="
    assert table1.issue20_findings({"simulator targets": {"dagger": gd32}, "held-out renders": {}}) == []


def test_graf_generator_branch_loads_the_shipped_car() -> None:
    """`--generator graf` without `--checkpoint` is the shipped GRAF car; its cache tag names the field's weights and
    its results get the `_car` suffix; the voxel default stays the mug."""
    from experiments import common

    args = table1.build_parser().parse_args(["--generator", "graf", "--quick"])
    generator = common.load_generator(args)
    assert args.checkpoint == "car" and type(generator).__name__ == "GrafGenerator"
    tag = common.generator_tag(args, generator)
    assert tag.startswith("graf-car-") and tag.endswith(f"-{generator.image_size}px-z{generator.latent_dim}")
    assert common.result_name(args, generator, "table1") == "table1_car"
    voxel = table1.build_parser().parse_args([])
    assert voxel.checkpoint is None and voxel.generator == "voxel"
    common.load_generator(voxel)
    assert voxel.checkpoint == "mug"


def test_cache_refuses_a_policy_trained_on_other_generator_weights(tmp_path: Path) -> None:
    """The cache key names the generator by its checkpoint's name; a retrained checkpoint under the same name must
    not silently reuse the old policies: each entry records the generator's weights digest and a mismatch is refused.
    An entry without a digest (written before it was recorded) still loads."""
    from experiments import common

    args = table1.build_parser().parse_args(_common((tmp_path / "cache", tmp_path / "results")))
    args = common.resolve(args, table1.QUICK, table1.FULL)
    generator = common.load_generator(args)
    first, meta = common.trained_policy(args, generator, "bc", log=False)
    assert meta["generator_sha256"] == common.generator_digest(generator) and not meta["cached"]
    _, again = common.trained_policy(args, generator, "bc", log=False)
    assert again["cached"]
    (entry,) = (tmp_path / "cache" / "policies").glob("bc_*.json")
    record = json.loads(entry.read_text())
    other = common.load_generator(args)
    with torch.no_grad():
        next(iter(other.state_dict().values())).add_(1.0)  # "retrained" under the same name
    assert common.generator_digest(other) != common.generator_digest(generator)
    with pytest.raises(SystemExit, match="other generator weights.*--retrain"):
        common.trained_policy(args, other, "bc", log=False)
    entry.write_text(json.dumps({k: v for k, v in record.items() if k != "generator_sha256"}))
    _, legacy = common.trained_policy(args, other, "bc", log=False)  # no digest recorded: loaded as before
    assert legacy["cached"]


def test_every_results_markdown_names_its_commit_after_its_command() -> None:
    """A results file names its command and its commit: the Commit line follows the Command line, once."""
    from experiments import common

    lines = common.with_commit_line(["# t", "", "Command: `python x.py`", "", "body"], "abc123")
    assert lines[:5] == ["# t", "", "Command: `python x.py`", "", "Commit: `abc123`."] and lines[-1] == "body"
    assert common.with_commit_line(lines, "other") == lines


def test_shipped_policy_weights_load_the_shipped_files_with_their_recipe() -> None:
    """`--policy-weights shipped`: DAgger / BC / SAC are the shipped files of the generator's checkpoint name (the
    weights of the file, bit for bit; the record names the file and its recipe); the hybrids share those weights;
    a generator without shipped policies is refused."""
    from navpose_core.policies.shipped import CHECKPOINTS

    from experiments import common

    args = common.resolve(table1.build_parser().parse_args(["--quick", "--policy-weights", "shipped"]),
                          table1.QUICK, table1.FULL)
    generator = common.load_generator(args)
    dagger, meta = common.trained_policy(args, generator, "dagger", log=False)
    saved = torch.load(CHECKPOINTS / "dagger_mug.ckpt", map_location="cpu", weights_only=True)["state_dict"]
    for key, value in dagger.state_dict().items():
        assert torch.equal(value, saved[key]), key
    assert meta["source"] == "shipped" and meta["file"].endswith("dagger_mug.ckpt")
    provenance = json.loads((CHECKPOINTS / "dagger_mug.json").read_text())
    assert meta["recipe"] == provenance["recipe"] and meta["train_seconds"] > 0
    assert meta["recipe"]["rounds"] == torch.load(CHECKPOINTS / "dagger_mug.ckpt", map_location="cpu",
                                                  weights_only=True)["imitation"]["round"]
    hybrid = common.with_steps(dagger, refine_steps=10)
    assert hybrid.hparams.refine_steps == 10 and torch.equal(hybrid.network.conv1.weight, dagger.network.conv1.weight)
    sac = common.trained_sac(args, generator, refine_steps=10)
    if sac is not None:  # the SAC plugin is installed
        policy, sac_meta = sac
        assert policy.hparams.refine_steps == 10 and sac_meta["file"].endswith("sac_mug.ckpt")
        assert sac_meta["env_steps"] > 0
    r = provenance["recipe"]
    text = common.shipped_recipe_text({"dagger": meta})
    assert "dagger_mug.ckpt" in text and f"{r['initial_samples']} + {r['rounds']} x {r['samples_per_round']}" in text
    if r.get("round_start_fraction"):
        assert f"{100 * r['round_start_fraction']:g} % of each round's samples at the episode start" in text
    tiny = common.resolve(table1.build_parser().parse_args(["--generator", "tiny", "--quick", "--policy-weights",
                                                            "shipped"]), table1.QUICK, table1.FULL)
    with pytest.raises(SystemExit, match="no shipped dagger policy"):
        common.trained_policy(tiny, common.load_generator(tiny), "dagger", log=False)


@pytest.mark.parametrize(("shipped", "variant"), [("dagger", "dagger_aug"), ("bc", "bc_noz")])
def test_a_variant_of_a_shipped_policy_differs_from_it_in_its_options_only(shipped, variant) -> None:
    """shipped_recipe_args: a variant trained with the shipped file's recipe (robustness' aug-trained DAgger,
    ablations' BC without the z loss) has the file's hyper-parameters and rounds but for the variant's options."""
    from navpose_core.policies.shipped import CHECKPOINTS

    from experiments import common

    args = common.resolve(table1.build_parser().parse_args(["--quick", "--policy-weights", "shipped"]),
                          table1.QUICK, table1.FULL)
    generator = common.load_generator(args)
    _, meta = common.trained_policy(args, generator, shipped, log=False)
    v_args = common.shipped_recipe_args(args, meta)
    checkpoint = torch.load(CHECKPOINTS / f"{shipped}_mug.ckpt", map_location="cpu", weights_only=True)
    assert v_args.rounds == meta["recipe"]["rounds"] == checkpoint["imitation"]["round"]
    built = common.build_policy(generator, variant, common.imitation_kwargs(v_args, variant, 0))
    ours = {k: v for k, v in dict(built.hparams).items() if k != "_class_path"}
    theirs = {k: v for k, v in dict(checkpoint["hyper_parameters"]).items() if k != "_class_path"}
    theirs.setdefault("batchnorm_samples", ours["batchnorm_samples"])  # files trained before the recalibration
    differ = {k for k in ours.keys() | theirs.keys() if ours.get(k) != theirs.get(k)}
    assert differ <= set(common.VARIANTS[variant][1]), differ
    assert common.imitation_kwargs(args, variant, 0).get("round_start_fraction") is None  # the presets: unchanged


def test_shipped_policy_weights_for_the_graf_car_use_its_dagger_and_train_the_rest() -> None:
    """`--generator graf --policy-weights shipped`: the car's DAgger is the shipped dagger_car file (bit for bit, its
    two-stage commands in the recipe text); no BC ships for the car, so BC is trained with the preset instead."""
    from navpose_core.policies.shipped import CHECKPOINTS

    from experiments import common

    args = common.resolve(table1.build_parser().parse_args(["--generator", "graf", "--quick", "--full-azimuth",
                                                            "--policy-weights", "shipped"]), table1.QUICK, table1.FULL)
    generator = common.load_generator(args)
    dagger, meta = common.trained_policy(args, generator, "dagger", log=False)
    saved = torch.load(CHECKPOINTS / "dagger_car.ckpt", map_location="cpu", weights_only=True)["state_dict"]
    for key, value in dagger.state_dict().items():
        assert torch.equal(value, saved[key]), key
    assert meta["source"] == "shipped" and common.has_shipped(args, "dagger") and not common.has_shipped(args, "bc")
    text = common.shipped_recipe_text({"dagger": meta})
    assert "dagger_car.ckpt" in text and "graf_car_dagger.py train" in text and " then " in text


def test_navigate_each_cached_resumes_from_its_cache_and_extends_it(tmp_path, tiny, monkeypatch):
    from experiments import common

    gd = common.gd_policy(tiny, starts=2, steps=2, full_azimuth=False)
    goals = gd.prior.sample(3, tiny.latent_dim, generator=torch.Generator().manual_seed(0))
    images, truth = common.render(tiny, goals), goals.pose
    first = common.navigate_each_cached(gd, images[:2], truth[:2], tmp_path, "abc")
    assert [r["target"] for r in first] == [0, 1] and len(list(tmp_path.glob("gd32_target*.json"))) == 2
    assert all(len(r["final"]) == 6 and r["cpu_s"] >= 0 and r["commit"] == "abc" for r in first)

    calls = []
    real = common.navigate_batches
    monkeypatch.setattr(common, "navigate_batches", lambda *a, **k: calls.append(1) or real(*a, **k))
    again = common.navigate_each_cached(gd, images, truth, tmp_path, "def")
    assert len(calls) == 1  # only the new third target is navigated; the first two come from the cache
    assert again[:2] == first and again[2]["target"] == 2 and again[2]["commit"] == "def"
