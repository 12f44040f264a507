"""Candidate policy files (``navpose_core/policies/checkpoints/candidates/``): not shipped names, but loadable files."""

from __future__ import annotations

import json

import pytest
import torch

from navpose_core.policies.shipped import CHECKPOINTS, shipped_names

CANDIDATES = sorted((CHECKPOINTS / "candidates").glob("*.ckpt"))
# shipped files exported from a learning curve went through the candidates folder and keep its record
EXPORTED = sorted(p for p in CHECKPOINTS.glob("*.ckpt") if "export" in json.loads(p.with_suffix(".json").read_text()))


def test_a_candidate_is_not_a_shipped_name():
    assert "candidates" not in " ".join(shipped_names("dagger"))


def test_the_exported_shipped_files_are_found():
    assert {"dagger_mug", "dagger_laptop", "dagger_bottle"} <= {p.stem for p in EXPORTED}


@pytest.mark.parametrize("path", CANDIDATES + EXPORTED, ids=[p.parent.name + "/" + p.stem for p in CANDIDATES + EXPORTED])
def test_candidate_loads_safely_with_provenance(path):
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    assert checkpoint["imitation"]["goals"].shape[0] == 0 and path.stat().st_size < 5 * 2**20
    provenance = json.loads(path.with_suffix(".json").read_text())
    for key in ("command", "labelled_samples", "wall_time_s", "cpu_time_s", "seed", "commit", "generator", "measured"):
        assert key in provenance, key
    assert checkpoint["hyper_parameters"]["steps"] == provenance["recipe"]["steps"]
