"""Eval-mode agreement on training samples: stored running stats vs stats re-estimated over training batches."""
import sys, torch
from navpose_core.registry import load_plugin
from navpose_core.policies.imitation import BCPolicy
from navpose_core.state import NavState
from navpose_core.expert import expert_action
from navpose_core.data.render_workers import render_vectors
torch.set_num_threads(1)
gen = load_plugin("generator", "voxel")(checkpoint="mug")
ck = sys.argv[1]
pol = BCPolicy.load_from_checkpoint(ck, generator=gen, map_location="cpu")
net = pol.network
c = torch.load(ck, weights_only=True, map_location="cpu")["imitation"]
g, s = c["goals"], c["states"]
torch.manual_seed(1)
idx = torch.randperm(g.shape[0])
fit, test = idx[:2048], idx[2048:2304]
with torch.no_grad():
    tf, rf = render_vectors(gen, g[fit]), render_vectors(gen, s[fit])
    tt, rt = render_vectors(gen, g[test]), render_vectors(gen, s[test])
    e = expert_action(pol.prior, NavState.from_vector(g[test]), NavState.from_vector(s[test]), pol.label_clip)
big = e.rotation[:, 0].abs() > 0.3
start = (s[test][:, :6] == pol.prior.initial_state(1, gen.latent_dim).as_vector()[:, :6]).all(1)
def agree(a):
    ok = torch.sign(a.rotation[:, 0]) == torch.sign(e.rotation[:, 0])
    return f"all {ok[big].float().mean():.3f} start {ok[big & start].float().mean():.3f} random {ok[big & ~start].float().mean():.3f}"
bns = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
stored = [(m.running_mean.clone(), m.running_var.clone()) for m in bns]
with torch.no_grad():
    net.eval(); print("eval stored running stats:", agree(net.act(tt, rt)))
    net.train(); print("train mode, test batch of 256:", agree(net.act(tt, rt)))
    for m in bns: m.reset_running_stats(); m.momentum = None
    for i in range(0, 2048, 64): net.act(tf[i:i+64], rf[i:i+64])
    net.eval(); print("eval, stats re-estimated (32 training batches of 64):", agree(net.act(tt, rt)))
    for i, m in enumerate(bns):
        dm = ((m.running_mean - stored[i][0]).abs() / m.running_var.sqrt())
        print(f"  bn{i}: |stored - re-estimated mean| / sd: mean {dm.mean():.3f} max {dm.max():.3f}; var ratio stored/re-est "
              f"min {(stored[i][1] / m.running_var).min():.2f} max {(stored[i][1] / m.running_var).max():.2f}")
