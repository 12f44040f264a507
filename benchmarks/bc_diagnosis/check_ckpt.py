import math, sys, torch
from navpose_core.registry import load_plugin
from navpose_core.policies.imitation import BCPolicy
from navpose_core.state import NavState
from navpose_core.expert import expert_action
from navpose_core.data.render_workers import render_vectors
torch.set_num_threads(1)
gen = load_plugin("generator", "voxel")(checkpoint="mug")
ck = sys.argv[1]
pol = BCPolicy.load_from_checkpoint(ck, generator=gen, map_location="cpu")
pol.eval()
c = torch.load(ck, weights_only=True, map_location="cpu")["imitation"]
g, s = c["goals"], c["states"]
idx = torch.arange(0, g.shape[0], g.shape[0] // 300)[:300]
gg, ss = g[idx], s[idx]
with torch.no_grad():
    t, r = render_vectors(gen, gg), render_vectors(gen, ss)
    a = pol.network.act(t, r, deterministic=True)
    e = expert_action(pol.prior, NavState.from_vector(gg), NavState.from_vector(ss), pol.label_clip)
az_a, az_e = a.rotation[:, 0], e.rotation[:, 0]
big = az_e.abs() > 0.3
print("periodic", pol.prior.periodic_azimuth, "symmetric", pol.prior.symmetric)
print("train samples: sign agree (|label az|>17deg):", (torch.sign(az_a[big]) == torch.sign(az_e[big])).float().mean().item(), int(big.sum()))
start = (ss[:, :6] == pol.prior.initial_state(1, gen.latent_dim).as_vector()[:, :6]).all(1)
print("at start:", int(start.sum()), "agree", (torch.sign(az_a[big & start]) == torch.sign(az_e[big & start])).float().mean().item())
print("random state: agree", (torch.sign(az_a[big & ~start]) == torch.sign(az_e[big & ~start])).float().mean().item())
for i in range(8):
    print(f"goal az {math.degrees(gg[i,0]):7.1f} state az {math.degrees(ss[i,0]):7.1f} label {math.degrees(az_e[i]):7.1f} act {math.degrees(az_a[i]):7.1f}")
