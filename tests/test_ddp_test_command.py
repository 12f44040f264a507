"""`navpose test` under DDP on CPU (gloo, 2 processes): REAL275 and a navpose dataset folder give the same report
and the same NOCS export as one process, every target scored once (issue 19)."""

from __future__ import annotations

import importlib.util
import json
import pickle
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from navpose_core.commands.main import main
from navpose_core.data.datamodule import NavposeDataModule, NavposeDataset
from navpose_core.data.sharding import evaluation_sampler
from navpose_core.data.synth import SynthConfig, synthesize
from navpose_core.errors import ConfigError
from navpose_core.metrics.pose_metrics import IndexedStates, NavigationMetric
from navpose_core.policies.gd import GDPolicy
from navpose_core.testing import TinyGenerator

_spec = importlib.util.spec_from_file_location("_real275_fixture", Path(__file__).parent / "nocs" / "test_real275.py")
_fixture = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_fixture)

TINY = ["--generator", "navpose_core.testing.TinyGenerator", "--policy.steps", "2", "--trainer.logger", "false",
        "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false",
        "--trainer.accelerator", "cpu"]


def _processes(devices: int, strategy: str) -> list[str]:
    return ["--trainer.devices", str(devices), "--trainer.strategy", strategy if devices > 1 else "auto"]


def _without_timing(obj):
    """The report without what differs from run to run (wall times, creation time, command line)."""
    if isinstance(obj, dict):
        return {k: _without_timing(v) for k, v in obj.items()
                if "second" not in k and k not in ("created", "meta", "command", "commit")}
    if isinstance(obj, list):
        return [_without_timing(v) for v in obj]
    return obj


class _Sized(torch.utils.data.Dataset):
    def __init__(self, n: int) -> None:
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> int:
        return i


class _Rank:
    def __init__(self, rank: int, world: int) -> None:
        self.global_rank, self.world_size = rank, world


def test_evaluation_shards_deal_out_whole_batches_once_without_padding():
    data = _Sized(7)
    assert evaluation_sampler(data, _Rank(0, 1), 2) is None  # one process: in order, no sampler
    samplers = [evaluation_sampler(data, _Rank(r, 3), 2) for r in range(3)]
    assert all(isinstance(s, torch.utils.data.DistributedSampler) for s in samplers)  # Lightning keeps them
    # one-process batches [0, 1] [2, 3] [4, 5] [6]: rank r takes batches r, r + 3, ...; nothing repeated
    assert [list(s) for s in samplers] == [[0, 1, 6], [2, 3], [4, 5]]
    assert [len(s) for s in samplers] == [3, 2, 2]
    batches = [b.tolist() for s in samplers for b in torch.utils.data.DataLoader(data, batch_size=2, sampler=s)]
    assert sorted(batches) == [[0, 1], [2, 3], [4, 5], [6]]  # the loader rebuilds the one-process batches
    with pytest.raises(ConfigError, match="5 targets in 2 batches of 4 for 3 processes"):
        evaluation_sampler(_Sized(5), _Rank(0, 3), 4)
    assert evaluation_sampler(_Sized(0), _Rank(0, 3), 4) is None  # an empty split (no val images): all ranks skip


def test_metrics_keep_each_target_once_in_index_order():
    """A padded shard (torch's DistributedSampler repeats samples) must not count a target twice."""
    metric = NavigationMetric()
    for idx in ([2, 0], [1, 2]):  # rank 0's rows, then rank 1's with a padded repeat of target 2
        n = len(idx)
        metric.update(torch.tensor(idx), torch.tensor(idx, dtype=torch.float64), torch.zeros(n), 0.1,
                      torch.zeros(n, 6), torch.zeros(n, 6))
    records = metric.compute()
    assert records.index.tolist() == [0, 1, 2] and records.rotation_error_deg.tolist() == [0.0, 1.0, 2.0]
    states = IndexedStates()
    states.update(torch.tensor([3, 1]), torch.tensor([[3.0], [1.0]]))
    states.update(torch.tensor([3]), torch.tensor([[9.0]]))
    index, vectors = states.compute()
    assert index.tolist() == [1, 3] and vectors[:, 0].tolist() == [1.0, 3.0]


def test_dataset_items_carry_their_index(tmp_path):
    root = synthesize(SynthConfig(category="mug", out=tmp_path / "mug", instances=3, views=2, size=16, seed=0,
                                  purpose="navigation", supersample=1), progress=False)
    ds = NavposeDataset(root, "train")
    assert [ds[i]["index"] for i in range(len(ds))] == list(range(len(ds)))


@pytest.mark.slow
def test_real275_under_ddp_writes_the_same_export_and_report_as_one_process(tmp_path):
    """The hybrid (an untrained network, then 2 GD steps): its results depend on the batch a target is navigated
    in, so the ranks must get the one-process batches ([0, 1] and [2] of the 3 laptop detections)."""
    _fixture.build(tmp_path / "data")
    out = {}
    hybrid = ["--policy", "dagger+gd2", "--policy.allow_untrained", "true", "--policy.hidden_dim", "16",
              "--policy.refine_loss", "l1"]
    for devices in (1, 2):
        report = tmp_path / f"report{devices}"
        code = main(["test", *TINY, *hybrid, "--generator.category", "laptop", "--data", "real275",
                     f"--data.root={tmp_path / 'data'}", "--data.batch_size", "2", f"--policy.report_dir={report}",
                     *_processes(devices, "ddp_fork")])
        assert code == 0
        out[devices] = report
    one, two = out[1], out[2]
    names = sorted(p.name for p in (one / "results").iterdir())
    assert names == sorted(p.name for p in (two / "results").iterdir())
    assert len(names) == 3 and all(n.startswith("results_") and n.endswith(".pkl") for n in names)  # once per image
    evaluated = 0
    for name in names:
        a, b = (pickle.loads((d / "results" / name).read_bytes()) for d in (one, two))
        np.testing.assert_array_equal(a["pred_RTs_ours"], b["pred_RTs_ours"])
        evaluated += int((np.abs(b["pred_RTs_ours"]).sum(axis=(1, 2)) > 0).sum())
    assert evaluated == 3  # the 3 laptop detections, each with a pose, none left out
    a, b = (json.loads((d / "report.json").read_text()) for d in (one, two))
    assert _without_timing(a) == _without_timing(b)
    assert not list(two.glob("*.tmp*")) and not list((two / "results").glob("*.tmp*"))


@pytest.mark.slow
def test_dataset_folder_under_ddp_gives_the_same_records_as_one_process(tmp_path, capfd):
    root = synthesize(SynthConfig(category="mug", out=tmp_path / "mug", instances=3, views=3, size=16, seed=0,
                                  split=(0.0, 0.0, 1.0), purpose="navigation", supersample=1), progress=False)
    reports = {}
    for devices in (1, 2):
        report = tmp_path / f"report{devices}"
        capfd.readouterr()
        code = main(["test", *TINY, "--policy", "gd", "--policy.loss", "l1", "--generator.image_size", "16",
                     f"--data.root={root}", "--data.batch_size", "2", f"--policy.report_dir={report}",
                     *_processes(devices, "ddp_spawn")])
        assert code == 0
        reports[devices] = json.loads((report / "report.json").read_text())
    one, two = reports[1], reports[2]
    assert _without_timing(one) == _without_timing(two)
    text = json.dumps(two)
    assert '"index": 8' in text and '"index": 9' not in text  # 9 targets (3 x 3, odd: uneven shards), each once
    # the spawned rank-0 process printed the table once, and the spawned processes were as quiet as one process
    printed = capfd.readouterr()
    assert printed.out.count(f"report: {tmp_path / 'report2' / 'report.json'}") == 1
    said = printed.out + printed.err
    assert not [n for n in ("GPU available", "litlogger", "litmodels", "sync_dist=True") if n in said], said[-2000:]


class _RecordBatches(L.Callback):
    """Each rank writes the target indices of the batches it navigated."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.seen: list[list[int]] = []

    def on_test_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0) -> None:
        self.seen.append(batch["index"].tolist())

    def on_test_end(self, trainer, pl_module) -> None:
        (self.folder / f"rank{trainer.global_rank}.json").write_text(json.dumps(self.seen))


@pytest.mark.slow
def test_each_rank_navigates_its_own_one_process_batches_even_with_lightnings_sampler_on(tmp_path):
    """Lightning's default ``use_distributed_sampler=True`` keeps navpose's shards (it would otherwise pad)."""
    root = synthesize(SynthConfig(category="mug", out=tmp_path / "mug", instances=5, views=1, size=16, seed=0,
                                  split=(0.0, 0.0, 1.0), purpose="navigation", supersample=1), progress=False)
    policy = GDPolicy(TinyGenerator(image_size=16, latent_dim=2), steps=1, loss="l1", report_dir=str(tmp_path / "r"))
    trainer = L.Trainer(accelerator="cpu", devices=2, strategy="ddp_fork", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, inference_mode=False, callbacks=[_RecordBatches(tmp_path)])
    trainer.test(policy, datamodule=NavposeDataModule(root, batch_size=2), verbose=False)
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert ranks == [[[0, 1], [4]], [[2, 3]]]  # one-process batches [0, 1] [2, 3] [4], dealt out; none repeated
    report = json.loads((tmp_path / "r" / "report.json").read_text())
    assert '"index": 4' in json.dumps(report) and report["results"]["gd"]["tiny"]["n"] == 5
