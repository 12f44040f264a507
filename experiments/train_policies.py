"""Train (or load from the cache) the BC / DAgger variants the experiments share.

The experiments train what they need on first use; running this first just does all of it in one go and
prints each variant's training time (the efficiency experiment reports these times).

    python experiments/train_policies.py --quick                       # dagger, bc, bc_noz, dagger_aug
    python experiments/train_policies.py --quick --variants dagger,bc --train-seeds 0,1
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments import common  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    common.add_common_args(p)
    p.add_argument("--variants", default=",".join(common.VARIANTS), help="comma list of " + ", ".join(common.VARIANTS))
    p.add_argument("--train-seeds", default=None, help="comma list of training seeds (default: --seed)")
    args = common.resolve(p.parse_args(argv), common.TRAIN_QUICK, common.TRAIN_FULL)
    common.setup(args)
    generator = common.load_generator(args)
    seeds = [int(s) for s in args.train_seeds.split(",")] if args.train_seeds else [args.seed]
    for seed in seeds:
        for variant in [v.strip() for v in args.variants.split(",") if v.strip()]:
            _, meta = common.trained_policy(args, generator, variant, seed=seed)
            print(f"[train] {variant} seed {seed}: {meta['train_seconds']:.0f} s{' (cached)' if meta['cached'] else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
