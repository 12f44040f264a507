"""Small BC through the benchmark's Lightning path; eval-mode single step from the start on full-circle goals.

python benchmarks/bc_diagnosis/small_bc.py --initial 4096 --rounds 2 --per-round 1024 --start-fraction 0.5 [--joint-bn]
"""
import argparse, sys, time
sys.path.insert(0, "benchmarks")
import torch
import lightning as L
from navpose_core.registry import load_plugin
from navpose_core.policies.imitation import BCPolicy
from navpose_core.networks.policy_network import PolicyNetwork
from navpose_core.geometry import state_rotation_error
from navpose_core.expert import expert_action
from navpose_core.metrics.intervals import wilson_interval
from policy_benchmark import train

p = argparse.ArgumentParser()
p.add_argument("--initial", type=int, default=4096)
p.add_argument("--rounds", type=int, default=2)
p.add_argument("--per-round", type=int, default=1024)
p.add_argument("--passes", type=int, default=4)
p.add_argument("--start-fraction", type=float, default=0.5)
p.add_argument("--targets", type=int, default=100)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--out", default="runs/diag/small")
p.add_argument("--load", default=None, help="evaluate this bc checkpoint, no training")
p.add_argument("--recalibrate", action="store_true")
p.add_argument("--joint-bn", action="store_true", help="monkeypatch: both streams through one BN call in training (tried, not the fix)")
a = p.parse_args()
torch.set_num_threads(1)
if a.joint_bn:
    orig = PolicyNetwork.encode
    def encode(self, target, rendering, target_features=None):
        if target_features is not None or not self.training:
            return orig(self, target, rendering, target_features)
        n = target.shape[0]
        both = torch.cat([target, rendering])
        r, t = self._encode_rotation(both), self._encode_translation(both)
        return torch.cat([r[:n], r[n:]], 1), torch.cat([t[:n], t[n:]], 1)
    PolicyNetwork.encode = encode
L.seed_everything(a.seed, verbose=False)
gen = load_plugin("generator", "voxel")(checkpoint="mug")
pol = BCPolicy(gen, steps=1, samples_per_round=a.per_round, initial_samples=a.initial, passes_per_round=a.passes,
               start_fraction=a.start_fraction, full_azimuth=True, seed=a.seed)
t0 = time.process_time()
if a.load:
    pol = BCPolicy.load_from_checkpoint(a.load, generator=gen, map_location='cpu'); secs = 0.0
    if a.recalibrate:
        pol.aggregate.cache_renderings = False; pol.recalibrate_batchnorm()
else:
    secs = train(pol, a.rounds, __import__("pathlib").Path(a.out), "bc")
prior = pol.prior
rng = torch.Generator().manual_seed(12345)
goal = prior.sample(a.targets, gen.latent_dim, generator=rng)
with torch.no_grad():
    target = gen.render(goal)
    start = prior.initial_state(a.targets, gen.latent_dim)
    rendering = gen.render(start)
    pol.network.eval()
    act = pol.network.act(target, rendering)
    label = expert_action(prior, goal, start, pol.label_clip)
    final = prior.clamp(start + act)
    err = torch.rad2deg(state_rotation_error(final.rotation, goal.rotation, prior.symmetric))
big = label.rotation[:, 0].abs() > 0.3
agree = (torch.sign(act.rotation[big, 0]) == torch.sign(label.rotation[big, 0])).float().mean().item()
k = int((err <= 30).sum())
lo, hi = wilson_interval(k, a.targets)
print(f"RESULT {vars(a)} train_s {secs:.0f} cpu {time.process_time() - t0:.0f} az-sign-agree {agree:.3f} (n={int(big.sum())}) "
      f"AP30 {100 * k / a.targets:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] median err {err.median():.1f}")
