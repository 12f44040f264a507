"""Is the stored BN average bad by batch noise or by weight drift? Same final weights, EMA (momentum 0.1) over the
last 30 simulated training steps of random aggregate batches (target then rendering, 64 each), 6 draws."""
import sys, torch
from navpose_core.registry import load_plugin
from navpose_core.policies.imitation import BCPolicy
from navpose_core.geometry import state_rotation_error
from navpose_core.expert import expert_action
from navpose_core.data.render_workers import render_vectors
from navpose_core.metrics.intervals import wilson_interval
torch.set_num_threads(1)
gen = load_plugin("generator", "voxel")(checkpoint="mug")
pol = BCPolicy.load_from_checkpoint(sys.argv[1], generator=gen, map_location="cpu")
net = pol.network
c = torch.load(sys.argv[1], weights_only=True, map_location="cpu")["imitation"]
g, s = c["goals"], c["states"]
pool = torch.randperm(g.shape[0], generator=torch.Generator().manual_seed(5))[:1920]
with torch.no_grad():
    tp, rp = render_vectors(gen, g[pool]), render_vectors(gen, s[pool])
prior = pol.prior
goal = prior.sample(200, gen.latent_dim, generator=torch.Generator().manual_seed(12345))
with torch.no_grad():
    target = gen.render(goal); start = prior.initial_state(200, gen.latent_dim); rendering = gen.render(start)
label = expert_action(prior, goal, start, pol.label_clip)
big = label.rotation[:, 0].abs() > 0.3
bns = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
def evaluate(name):
    net.eval()
    with torch.no_grad():
        act = net.act(target, rendering)
    final = prior.clamp(start + act)
    err = torch.rad2deg(state_rotation_error(final.rotation, goal.rotation, prior.symmetric))
    agree = (torch.sign(act.rotation[big, 0]) == torch.sign(label.rotation[big, 0])).float().mean().item()
    k = int((err <= 30).sum()); lo, hi = wilson_interval(k, 200)
    print(f"RES {name}: az sign agree {agree:.3f} AP30 {k / 2:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]")
evaluate("stored (training's average)")
for trial in range(6):
    order = torch.Generator().manual_seed(100 + trial)
    net.train()
    with torch.no_grad():
        for step in range(30):
            i = torch.randint(0, 1920, (64,), generator=order)
            net.raw_action(tp[i], rp[i])
    evaluate(f"EMA of 30 random batches, final weights, draw {trial}")
