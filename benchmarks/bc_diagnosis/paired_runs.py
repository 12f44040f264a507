"""Paired per-target differences between two policy-benchmark runs on the same 200 targets (AP10 / AP30)."""
import json, sys
import numpy as np
from navpose_core.metrics.intervals import paired_difference
old, new = (json.load(open(p)) for p in sys.argv[1:3])
for pol in ("gd", "bc", "dagger", "dagger+gd10"):
    a, b = (np.array([t["rotation_error_deg"] for t in d["results"][pol]["mug"]["targets"]]) for d in (new, old))
    ga, gb = ([t["goal"][:6] for t in d["results"][pol]["mug"]["targets"]] for d in (new, old))
    assert np.allclose(ga, gb, atol=1e-5), "targets differ"
    out = []
    for thr in (10, 30):
        d = paired_difference((a <= thr).astype(float), (b <= thr).astype(float)).as_dict(100.0)
        out.append(f"AP{thr} new {100 * (a <= thr).mean():.1f} old {100 * (b <= thr).mean():.1f} diff {d['difference']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]")
    print(pol, len(a), "; ".join(out))
