"""BC alone on the policy benchmark's 200 targets (SimulatorTargets seed 1, full azimuth) with the benchmark's evaluator."""
import sys, torch
from pathlib import Path
from navpose_core.registry import load_plugin
from navpose_core.policies.imitation import BCPolicy
from navpose_core.data.simulator import SimulatorTargets
from navpose_core.evaluate import evaluate_policies
from navpose_core.metrics.pose_metrics import summarize_records
from navpose_core.policies.base import TRANSLATION_UNIT
torch.set_num_threads(1)
gen = load_plugin("generator", "voxel")(checkpoint="mug")
bc = BCPolicy.load_from_checkpoint(sys.argv[1], generator=gen, map_location="cpu")
if len(sys.argv) > 3 and sys.argv[3] == "recalibrate":
    bc.batchnorm_samples = 4096; bc.aggregate.cache_renderings = False; bc.recalibrate_batchnorm()
data = SimulatorTargets(num_targets=200, seed=1, full_azimuth=True)
comp = evaluate_policies([bc], data, Path(sys.argv[2]), title="bc only")
for ev in comp.evaluations:
    s = summarize_records(ev.records, TRANSLATION_UNIT)
    print("RES", ev.policy, ev.n, {k: round(100 * s.ap_rot[k], 1) for k in (10.0, 30.0)},
          {k: [round(100 * v, 1) for v in s.ap_rot_ci[k]] for k in (10.0, 30.0)}, "median", round(s.median_rot_err_deg, 1))
