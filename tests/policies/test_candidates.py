"""Candidate policy files (``navpose_core/policies/checkpoints/candidates/``): not shipped names, but loadable files."""

from __future__ import annotations

import json

import pytest
import torch

from navpose_core.policies.shipped import CHECKPOINTS, shipped_names

CANDIDATES = sorted((CHECKPOINTS / "candidates").glob("*.ckpt"))


def test_a_candidate_is_not_a_shipped_name():
    assert "candidates" not in " ".join(shipped_names("dagger"))


@pytest.mark.parametrize("path", CANDIDATES, ids=[p.stem for p in CANDIDATES])
def test_candidate_loads_safely_with_provenance(path):
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    assert checkpoint["imitation"]["goals"].shape[0] == 0 and path.stat().st_size < 5 * 2**20
    provenance = json.loads(path.with_suffix(".json").read_text())
    for key in ("command", "labelled_samples", "wall_time_s", "cpu_time_s", "seed", "commit", "generator", "measured"):
        assert key in provenance, key
    assert checkpoint["hyper_parameters"]["steps"] == provenance["recipe"]["steps"]
