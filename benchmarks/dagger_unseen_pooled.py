"""Both training seeds of ``benchmarks/dagger_unseen.py``, paired per target: agreement and the pooled result.

Reads ``dagger_unseen.json`` (seed 0) and ``dagger_unseen_seed<S>.json`` (seed S), which hold every target's
rotation error (``rot_err_deg``) on the same test sets (the same held-out renders and simulator goals: the script
checks their commands and sizes). Per variant and test set:

* per seed, the variant's paired difference to ``paper`` (Table 1's mean AP_rot over 10/30/60 deg, points);
* agreement: seed S - seed 0 of that difference, paired over the same targets (the seeds agree when its interval
  covers 0), and of each variant's own AP;
* pooled: every target's hits averaged over the two seeds, the variant - ``paper`` paired-bootstrap interval over
  targets ("held" only when it excludes 0). Two training seeds: the interval is over targets, training-seed variation
  enters only through the two seeds averaged.

    python benchmarks/dagger_unseen_pooled.py [--seed 1]

Writes ``benchmarks/results/dagger_unseen_pooled.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

TEST_SETS = (("heldout", "held-out renders"), ("simulator", "simulator targets"))


def table1_hits(rot_err_deg: list[float]) -> np.ndarray:
    """(N, 3) hits at 10/30/60 deg: the per-target form of Table 1's mean AP_rot."""
    import torch

    from experiments import common

    rot = torch.tensor(rot_err_deg, dtype=torch.float64)
    return np.asarray(common.per_target({"rot": rot, "trans": torch.zeros_like(rot)}, "table1_mean_AP_rot"),
                      dtype=np.float64)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=1, help="the second training seed (the first is 0)")
    p.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    args = p.parse_args(argv)

    from _provenance import git_commit

    from experiments import common
    from navpose_core.metrics.intervals import bootstrap_interval

    commit = git_commit()
    runs = {0: json.loads((args.results / "dagger_unseen.json").read_text()),
            args.seed: json.loads((args.results / f"dagger_unseen_seed{args.seed}.json").read_text())}
    a, b = runs[0], runs[args.seed]
    if a["heldout"]["command"] != b["heldout"]["command"] or a["sim_targets"] != b["sim_targets"]:
        raise SystemExit("the two seeds' test sets differ: not pairable")
    variants = [v for v in a["results"] if v in b["results"]]
    if "paper" not in variants:
        raise SystemExit("both files need the 'paper' variant")
    for r in runs.values():
        for v in variants:
            for t, _ in TEST_SETS:
                if "rot_err_deg" not in r["results"][v][t]:
                    raise SystemExit(f"{v} / {t}: no per-target errors (re-run benchmarks/dagger_unseen.py)")

    hits = {s: {v: {t: table1_hits(r["results"][v][t]["rot_err_deg"]) for t, _ in TEST_SETS} for v in variants}
            for s, r in runs.items()}

    def pts(d: object) -> list[float]:
        return [100 * d.difference, 100 * d.low, 100 * d.high, d.n]  # type: ignore[attr-defined]

    out: dict[str, dict] = {}
    for t, _ in TEST_SETS:
        out[t] = {}
        for v in variants:
            h0, h1 = hits[0][v][t], hits[args.seed][v][t]
            p0, p1 = hits[0]["paper"][t], hits[args.seed]["paper"][t]
            if not (h0.shape == h1.shape == p0.shape == p1.shape):
                raise SystemExit(f"{v} / {t}: the seeds saw different numbers of targets")
            pooled = (h0 + h1) / 2
            entry = {"ap_seed0": 100 * h0.mean(), f"ap_seed{args.seed}": 100 * h1.mean(),
                     "ap_pooled": 100 * pooled.mean(), "ap_pooled_ci95": [100 * x for x in
                                                                          bootstrap_interval(pooled)],
                     "seed_minus_seed0": pts(common.paired(h1, h0)), "n": int(h0.shape[0])}
            if v != "paper":
                d0, d1 = common.paired(h0, p0), common.paired(h1, p1)
                dd = common.paired(h1 - p1, h0 - p0)  # (vs paper at seed S) - (vs paper at seed 0), per target
                dp = common.paired(pooled, (p0 + p1) / 2)
                entry.update({"vs_paper_seed0": pts(d0), f"vs_paper_seed{args.seed}": pts(d1),
                              "vs_paper_seed_difference": pts(dd), "vs_paper_pooled": pts(dp),
                              "vs_paper_pooled_verdict": common.verdict(dp),
                              "seeds_agree": bool(dd.low <= 0 <= dd.high)})
            out[t][v] = entry

    cmd = "python benchmarks/dagger_unseen_pooled.py " + " ".join(argv if argv is not None else sys.argv[1:])
    record = {"command": cmd.strip(), "commit": commit, "sources": {
        str(s): {"file": "benchmarks/results/" + ("dagger_unseen.json" if s == 0 else f"dagger_unseen_seed{s}.json"),
                 "command": r["command"], "commit": r["commit"]} for s, r in runs.items()}, "results": out}
    (args.results / "dagger_unseen_pooled.json").write_text(json.dumps(record, indent=2) + "\n")

    def f(x: list[float]) -> str:
        return f"{x[0]:+.1f} [{x[1]:+.1f}, {x[2]:+.1f}]"

    s = args.seed
    md = [f"# DAgger on unseen objects: training seeds 0 and {s} paired per target", "",
          f"Command: `{record['command']}` on commit `{commit}`.", "",
          f"Sources: seed 0 `{a['command']}` (commit `{a['commit']}`), seed {s} `{b['command']}` (commit "
          f"`{b['commit']}`); the same test sets ({a['heldout']['n']} held-out renders, {a['sim_targets']} simulator "
          "goals). Mean AP_rot = Table 1's mean over 10/30/60 deg (%); every difference is paired over the same "
          "targets with its paired-bootstrap 95 % interval (points). Pooled: each target's hits averaged over the two "
          "seeds; **held** only when the interval excludes 0. Agreement: (variant - paper at seed {s}) - (variant - "
          "paper at seed 0) per target; the seeds agree when its interval covers 0.".format(s=s), ""]
    for t, title in TEST_SETS:
        md += [f"## {title}", "", f"| variant | AP seed 0 | AP seed {s} | pooled AP [95 %] | vs paper seed 0 | "
               f"vs paper seed {s} | seed {s} - seed 0 of it | vs paper pooled | verdict (pooled) |",
               "|---|---:|---:|---:|---|---|---|---|---|"]
        for v in variants:
            e = out[t][v]
            lo, hi = e["ap_pooled_ci95"]
            row = f"| {v} | {e['ap_seed0']:.1f} | {e[f'ap_seed{s}']:.1f} | {e['ap_pooled']:.1f} [{lo:.1f}, {hi:.1f}] |"
            if v == "paper":
                row += f" – | – | – (AP seed {s} - seed 0: {f(e['seed_minus_seed0'])}) | – | – |"
            else:
                row += (f" {f(e['vs_paper_seed0'])} | {f(e[f'vs_paper_seed{s}'])} | {f(e['vs_paper_seed_difference'])}"
                        f" | {f(e['vs_paper_pooled'])} | {e['vs_paper_pooled_verdict']} |")
            md.append(row)
        md.append("")
    md += ["Two training seeds only: the pooled interval is over test targets (each target's hits averaged over the "
           "seeds), so it narrows the target noise but says little about the spread over training seeds; the "
           "agreement column is the direct check that the two seeds give the same gain."]
    (args.results / "dagger_unseen_pooled.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
