"""A re-run of ``benchmarks/dagger_unseen.py`` paired per target with the file it replaces.

Both files hold every target's rotation error (``rot_err_deg``) on the same test sets (the script checks their
held-out command and simulator goal count). Per test set and variant: Table 1's mean AP_rot (10/30/60 deg) of each
run, new - old paired over the same targets, each run's variant - ``paper`` difference and its change between the
runs (paired per target), all with paired-bootstrap 95 % intervals (points).

    python benchmarks/dagger_unseen_rerun.py --old git:REV:benchmarks/results/dagger_unseen.json \
        --new benchmarks/results/dagger_unseen.json --name dagger_unseen_rerun

``--old`` / ``--new`` take a path or ``git:REV:PATH`` (read with ``git show``). Writes
``benchmarks/results/<name>.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

TEST_SETS = (("heldout", "held-out renders"), ("simulator", "simulator targets"))


def load(spec: str) -> dict[str, Any]:
    if spec.startswith("git:"):
        rev, _, path = spec[4:].partition(":")
        return json.loads(subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True, capture_output=True,
                                         text=True).stdout)
    return json.loads(Path(spec).read_text())


def compare(old: dict[str, Any], new: dict[str, Any]) -> dict[str, dict[str, dict[str, Any]]]:
    from dagger_unseen_pooled import table1_hits

    from experiments import common

    if old["heldout"]["command"] != new["heldout"]["command"] or old["sim_targets"] != new["sim_targets"]:
        raise SystemExit("the two runs' test sets differ: not pairable")
    variants = [v for v in new["results"] if v in old["results"]]

    def pts(d: Any) -> list[float]:
        return [100 * d.difference, 100 * d.low, 100 * d.high, d.n]

    out: dict[str, dict[str, dict[str, Any]]] = {}
    for t, _ in TEST_SETS:
        out[t] = {}
        hits = {name: {v: table1_hits(r["results"][v][t]["rot_err_deg"]) for v in variants}
                for name, r in (("old", old), ("new", new))}
        for v in variants:
            ho, hn = hits["old"][v], hits["new"][v]
            if ho.shape != hn.shape:
                raise SystemExit(f"{v} / {t}: the runs saw different numbers of targets")
            e: dict[str, Any] = {"ap_old": 100 * ho.mean(), "ap_new": 100 * hn.mean(),
                                 "new_minus_old": pts(common.paired(hn, ho)), "n": int(ho.shape[0])}
            if v != "paper" and "paper" in variants:
                po, pn = hits["old"]["paper"], hits["new"]["paper"]
                do, dn = common.paired(ho, po), common.paired(hn, pn)
                change = common.paired(hn - pn, ho - po)
                e.update({"vs_paper_old": pts(do), "vs_paper_new": pts(dn), "vs_paper_new_verdict": common.verdict(dn),
                          "vs_paper_change": pts(change)})
            out[t][v] = e
    return out


def markdown(record: dict[str, Any]) -> str:
    def f(x: list[float]) -> str:
        return f"{x[0]:+.1f} [{x[1]:+.1f}, {x[2]:+.1f}]"

    o, n = record["sources"]["old"], record["sources"]["new"]
    md = ["# DAgger on unseen objects: a re-run paired per target with the run it replaces", "",
          f"Command: `{record['command']}` on commit `{record['commit']}`.", "",
          f"Old: `{o['command']}` (commit `{o['commit']}`); new: `{n['command']}` (commit `{n['commit']}`); the same "
          "test sets. Mean AP_rot = Table 1's mean over 10/30/60 deg (%); every difference is paired over the same "
          "targets with its paired-bootstrap 95 % interval (points); **held** only when the interval excludes 0.", ""]
    for t, title in TEST_SETS:
        md += [f"## {title}", "", "| variant | AP old | AP new | new - old | vs paper old | vs paper new | verdict "
               "(new) | change of vs paper |", "|---|---:|---:|---|---|---|---|---|"]
        for v, e in record["results"][t].items():
            row = f"| {v} | {e['ap_old']:.1f} | {e['ap_new']:.1f} | {f(e['new_minus_old'])} |"
            if "vs_paper_new" in e:
                row += (f" {f(e['vs_paper_old'])} | {f(e['vs_paper_new'])} | {e['vs_paper_new_verdict']} | "
                        f"{f(e['vs_paper_change'])} |")
            else:
                row += " – | – | – | – |"
            md.append(row)
        md.append("")
    return "\n".join(md)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--old", required=True)
    p.add_argument("--new", default=str(ROOT / "benchmarks" / "results" / "dagger_unseen.json"))
    p.add_argument("--name", default="dagger_unseen_rerun")
    p.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    args = p.parse_args(argv)
    from _provenance import git_commit

    from navpose_core.io import atomic_write_text

    old, new = load(args.old), load(args.new)
    cmd = "python benchmarks/dagger_unseen_rerun.py " + " ".join(argv if argv is not None else sys.argv[1:])
    record = {"command": cmd.strip(), "commit": git_commit(),
              "sources": {k: {"file": s, "command": r["command"], "commit": r["commit"]}
                          for k, s, r in (("old", args.old, old), ("new", args.new, new))},
              "results": compare(old, new)}
    atomic_write_text(args.results / f"{args.name}.json", json.dumps(record, indent=2) + "\n")
    text = markdown(record)
    atomic_write_text(args.results / f"{args.name}.md", text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
