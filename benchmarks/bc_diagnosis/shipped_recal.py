"""Shipped BC mug: single step from the start on 100 prior goals, stored BN statistics vs recalibrated ones."""
import torch
from navpose_core.registry import load_plugin
from navpose_core.policies.imitation import BCPolicy
from navpose_core.geometry import state_rotation_error
from navpose_core.metrics.intervals import wilson_interval
torch.set_num_threads(1)
gen = load_plugin("generator", "voxel")(checkpoint="mug")
path = "navpose_core/policies/checkpoints/bc_mug.ckpt"
ck = torch.load(path, weights_only=True, map_location="cpu")
pol = BCPolicy(gen, **{k: v for k, v in ck["hyper_parameters"].items() if k != "_class_path"})
pol.load_state_dict(ck["state_dict"]); pol.on_load_checkpoint(ck)
net, prior = pol.network, pol.prior
goal = prior.sample(100, gen.latent_dim, generator=torch.Generator().manual_seed(1234))
with torch.no_grad():
    target = gen.render(goal); start = prior.initial_state(100, gen.latent_dim); rendering = gen.render(start)
def evaluate(name):
    net.eval()
    with torch.no_grad():
        final = prior.clamp(start + net.act(target, rendering))
    err = torch.rad2deg(state_rotation_error(final.rotation, goal.rotation, prior.symmetric))
    out = []
    for t in (10, 30):
        k = int((err <= t).sum()); lo, hi = wilson_interval(k, 100); out.append(f"AP{t} {k:.0f} [{100*lo:.1f}, {100*hi:.1f}]")
    print("RES", name, *out, f"median {err.median():.1f}", "errs", [round(float(e), 2) for e in err][:0])
    return err
e0 = evaluate("shipped bc_mug, stored statistics")
before = [m.running_mean.clone() for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
pol.aggregate.append(*pol._new_samples(4096, salt=0, on_policy=False))  # its round 0 (the shipped file holds no aggregate)
pol.batchnorm_samples = 4096; pol.aggregate.cache_renderings = False; pol.recalibrate_batchnorm()
print("RES stats change", max(float((a - m.running_mean).abs().max()) for a, m in zip(before, [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)])), "tracked", [int(m.num_batches_tracked) for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)][:1])
e1 = evaluate("shipped bc_mug, recalibrated (4096 of its aggregate)")
from navpose_core.metrics.intervals import paired_difference
for t in (10, 30):
    d = paired_difference((e1 <= t).float().numpy(), (e0 <= t).float().numpy())
    print("RES paired recalibrated - stored AP%d" % t, d.as_dict(100.0))
print("RES max |err recalibrated - stored| deg", float((e1 - e0).abs().max()), "mean", float((e1 - e0).abs().mean()))
