"""Behaviour is unchanged: seeded outputs equal the stored artefacts.

The simulator's traces and every discrete output (actions, steps, text, heightmaps, points) are compared bit
for bit; the policies' float outputs (logits, values, losses) within ``FLOAT_RTOL`` / ``FLOAT_ATOL``, since
float32 kernels round differently on other CPUs (an AMD EPYC gave differences up to 1.1e-6 relative on
the artefacts an Intel machine wrote), while a real change moves them by far more.

A change that alters behaviour on purpose regenerates them (``make artifacts``, see
``tests/regression_artifacts.py``) and says so in its commit message.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import regression_artifacts as ra

from erra_hub.tasks import TASK_IDS

REGENERATE = "if the change is intended, regenerate with `make artifacts` and say so in the commit"
FLOAT_RTOL, FLOAT_ATOL = 1e-4, 1e-5


SCORES = ("_logits", "_value", "_loss")  # the float outputs of a network; the rest is discrete or exact


def _same(key: str, got: np.ndarray, want: np.ndarray) -> bool:
    """Exact for discrete outputs, within the cross-CPU rounding for a network's scores."""
    if got.shape != want.shape or got.dtype != want.dtype:
        return False
    if key.endswith(SCORES):
        return bool(np.allclose(got, want, rtol=FLOAT_RTOL, atol=FLOAT_ATOL))
    return bool(np.array_equal(got, want))


@pytest.fixture(scope="module")
def stored_traces() -> dict:
    return json.loads(ra.ORACLE_TRACES.read_text())


@pytest.fixture(scope="module")
def policy_outputs() -> dict[str, np.ndarray]:
    return ra.policy_outputs()


def test_artifacts_cover_every_task(stored_traces):
    assert tuple(stored_traces) == TASK_IDS
    assert all(t["success"] for t in stored_traces.values())


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_oracle_episode_matches_its_trace(world, stored_traces, task_id):
    got, want = ra.oracle_trace(world, task_id), stored_traces[task_id]
    for i, (g, w) in enumerate(zip(got["decisions"], want["decisions"], strict=False)):
        assert g == w, f"{task_id}: decision {i} differs: {g} != {w}; {REGENERATE}"
    assert got == want, f"{task_id}: trace differs; {REGENERATE}"


def test_the_stored_scene_is_a_real_render():
    """The policies' input depth: the simulator's 1 mm grid, table and objects in view (not a blank)."""
    with np.load(ra.SCENE_DEPTH) as f:
        depth_mm = f["depth_mm"]
    assert depth_mm.shape == (240, 320) and depth_mm.dtype == np.uint16
    assert 600 < np.median(depth_mm) < 1400 and np.ptp(depth_mm) > 100


def test_policy_outputs_match_the_artifacts(policy_outputs):
    with np.load(ra.POLICIES) as f:
        stored = {k: f[k] for k in f.files}
    assert sorted(policy_outputs) == sorted(stored)
    differ = [k for k in stored if not _same(k, policy_outputs[k], stored[k])]
    assert not differ, f"outputs differ from tests/artifacts/policies.npz: {differ}; {REGENERATE}"


def test_the_comparison_bites(policy_outputs):
    """The stored scores are not all zeros or ties, and a change beyond the rounding tolerance is caught, as is
    a one-ulp change of a discrete output."""
    with np.load(ra.POLICIES) as f:
        logits, heightmap = f["fine_image_logits"], f["heightmap"]
    assert np.unique(logits).size > logits.size // 2
    assert _same("fine_image_logits", policy_outputs["fine_image_logits"], logits)
    nudged = logits * np.float32(1 + 10 * FLOAT_RTOL) + np.float32(10 * FLOAT_ATOL)
    assert not _same("fine_image_logits", nudged, logits)
    assert not _same("heightmap", np.nextafter(heightmap, np.float32(np.inf)), heightmap)
    assert all(
        k.endswith(SCORES)
        or policy_outputs[k].dtype.kind != "f"
        or k in ("heightmap", "points_stride4")
        or k.endswith("select_action")
        for k in policy_outputs
    )
