"""Regression artefacts: seeded outputs stored under ``tests/artifacts/``, compared exactly by
``tests/test_regression.py`` (LeRobot's backward-compatibility tests do the same for its policies).

They prove that a refactor changes no behaviour. A change that alters behaviour on purpose (a faster
simulator, a new network default) regenerates the affected artefacts and says so in its commit:

    python tests/regression_artifacts.py            # the oracle traces and the policy outputs
    python tests/regression_artifacts.py oracle     # only the oracle traces (a simulator change)
    python tests/regression_artifacts.py policies   # only the policy outputs (a policy change)
    python tests/regression_artifacts.py scene      # re-render the policies' input depth (rarely)

(``make artifacts`` runs the first.) Everything runs on one CPU thread: multi-threaded reductions may
round differently, and the comparison is bit-exact.

What is stored:
- ``oracle_traces.json``: one oracle episode per task (seed 1): the instruction, per decision the step
  and the SHA-256 of the observed depth, per primitive the action bins, the tactile bit after it, whether
  physics broke and whether the skill succeeded; the episode's success, primitive count and failure.
- ``scene_depth.npz``: one rendered depth image (uint16 mm) of a seeded scene, the input of the policy
  and heightmap artefacts. It is a fixed input, so that they do not change when the simulator does
  (rendering itself is pinned by the depth digests of the traces); ``scene`` re-renders it, after which
  ``policies`` must be regenerated too.
- ``policies.npz``: the tiny ``erra_coarse`` planner (three depth inputs) and the tiny ``erra_fine``
  policy (image and heightmap encoders), seeded: teacher-forced first-token logits and per-sample losses,
  decoded texts and step indices (coarse); logits, values and argmax actions (fine). Also the heightmap
  of the scene depth and the 3D view's back-projected point cloud.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
ORACLE_TRACES = ARTIFACTS / "oracle_traces.json"
SCENE_DEPTH = ARTIFACTS / "scene_depth.npz"
POLICIES = ARTIFACTS / "policies.npz"
TRACE_SEED = 1  # a test seed (odd): the oracle's success on it is also asserted by the task tests
DEPTH_TASK, DEPTH_SEED = "put_into_drawer_clean_table", 2  # a busy scene: drawer, trash, bin

INSTRUCTIONS = ["Please put the can into the drawer", "Please clean the table"]
TARGETS = ["Open the drawer", "Grasp an object"]
FINE_STEPS = ["Open the drawer", "Grasp the can"]
TACTILE = [0, 1]
TINY_FINE = dict(
    depth_size=(60, 80), conv_channels=(8, 16, 16), conv_kernels=(4, 4, 3), conv_strides=(2, 2, 1),
    depth_latent_dim=64, g_hidden_dim=32, hidden_dim=64,
)  # fmt: skip


def digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()[:16]


# ------------------------------------------------------------------------------------------ oracle
def oracle_trace(world, task_id: str, seed: int = TRACE_SEED) -> dict:
    """The oracle episode of ``task_id`` at ``seed`` as plain JSON data."""
    from erra_hub.envs.oracle import run_oracle_episode

    decisions: list[dict] = []

    def on_decision(ep, obs, nxt, plan):
        decisions.append(
            {"step": nxt, "depth": digest(obs.depth_m), "tactile": obs.tactile, "primitives": []}
        )

    def on_primitive(ep, obs, ctx, k, action, result, last, ok):
        decisions[-1]["primitives"].append(
            {
                "action": [int(a) for a in action],
                "tactile": int(ep.world.tactile()),
                "broken": result.broken,
                "skill_success": bool(ok),
            }
        )

    instruction = {}

    def first_decision(ep, obs, nxt, plan):
        instruction.setdefault("text", ep.instruction)
        on_decision(ep, obs, nxt, plan)

    out = run_oracle_episode(world, task_id, seed, on_decision=first_decision, on_primitive=on_primitive)
    return {
        "task_id": task_id,
        "seed": seed,
        "instruction": instruction["text"],
        "success": out.success,
        "primitives": out.primitives,
        "failure": out.failure,
        "decisions": decisions,
    }


def scene_depth_m() -> np.ndarray:
    """(240, 320) float32 metres: the stored scene depth (mm -> m, exact for the simulator's 1 mm steps)."""
    with np.load(SCENE_DEPTH) as f:
        return f["depth_mm"].astype(np.float32) / np.float32(1000.0)


def render_scene_depth(world) -> np.ndarray:
    from erra_hub.envs.episode import Episode

    depth_m = Episode(world, DEPTH_TASK, DEPTH_SEED).observe().depth_m
    return np.round(depth_m.astype(np.float64) * 1000.0).astype(np.uint16)


# ---------------------------------------------------------------------------------------- policies
def policy_outputs() -> dict[str, np.ndarray]:
    """Seeded outputs of the tiny policies, the heightmap and the point cloud on the stored scene depth."""
    import torch

    torch.set_num_threads(1)
    depth = scene_depth_m()
    depth_b = np.stack([depth, depth[:, ::-1].copy()])  # (2, H, W): two different images
    out: dict[str, np.ndarray] = {}
    out |= _coarse_outputs(depth_b)
    out |= _fine_outputs(depth_b)
    out |= _heightmap_outputs(depth_b)
    return out


def _coarse_outputs(depth_b: np.ndarray) -> dict[str, np.ndarray]:
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature

    from erra_hub.core.constants import DEPTH_KEY, NEXT_STEP_KEY, STATE_KEY
    from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig
    from erra_hub.policies.erra_coarse.modeling_erra_coarse import ErraCoarsePolicy
    from erra_hub.policies.processing import DepthToMetresProcessorStep

    inputs = {
        DEPTH_KEY: PolicyFeature(FeatureType.VISUAL, (1, 240, 320)),
        STATE_KEY: PolicyFeature(FeatureType.STATE, (1,)),
    }
    out = {}
    for depth_input in ("intensity", "height", "heightmap"):
        torch.manual_seed(0)
        cfg = ErraCoarseConfig(
            preset="paper",
            device="cpu",
            backbone="tiny",
            image_encoder="tiny",
            input_features=dict(inputs),
            depth_input=depth_input,
        )
        policy = ErraCoarsePolicy(cfg).eval()
        batch = {
            "task": list(INSTRUCTIONS),
            DEPTH_KEY: torch.from_numpy(depth_b)[:, None] * 1000.0,  # lerobot-train's default unit, mm
            STATE_KEY: torch.tensor([[float(t)] for t in TACTILE]),
            NEXT_STEP_KEY: list(TARGETS),
        }
        batch = DepthToMetresProcessorStep("mm").observation(batch)  # what the preprocessor hands the policy
        p = f"coarse_{depth_input}"
        with torch.no_grad():
            out[f"{p}_loss"] = policy.forward(batch, reduction="none")[0].numpy()
            instr, depth_m, tactile = policy._inputs_from_batch(batch)
            embeds, mask = policy.model._encoder_inputs(instr, depth_m, tactile)
            labels = policy.model._tokenize_targets(list(TARGETS))
            logits = policy.model.t5(inputs_embeds=embeds, attention_mask=mask, labels=labels).logits
            out[f"{p}_logits"] = logits[:, 0].float().numpy()
        for constrained in (False, True):
            texts = policy.predict_next_step(list(INSTRUCTIONS), depth_b, np.array(TACTILE), constrained)
            out[f"{p}_text_constrained{int(constrained)}"] = np.array(texts)
        out[f"{p}_select_action"] = policy.select_action(batch).numpy()
    return out


def _fine_outputs(depth_b: np.ndarray) -> dict[str, np.ndarray]:
    import torch

    from erra_hub.core.constants import ACTION_LANGUAGE_KEY, DEPTH_KEY, STATE_KEY
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    out = {}
    for encoder in ("image", "heightmap"):
        torch.manual_seed(0)
        kwargs = dict(TINY_FINE) if encoder == "image" else {"encoder": "heightmap"}
        policy = ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu", **kwargs)).eval()
        batch = {
            DEPTH_KEY: torch.from_numpy(depth_b)[:, None],
            ACTION_LANGUAGE_KEY: list(FINE_STEPS),
            STATE_KEY: torch.tensor([[float(t)] for t in TACTILE]),
        }
        with torch.no_grad():
            net = policy.model(*policy._batch_inputs(batch))
        p = f"fine_{encoder}"
        out[f"{p}_logits"] = net.logits.numpy()
        out[f"{p}_value"] = net.value.numpy()
        if net.xy_logits is not None:
            out[f"{p}_xy_logits"] = net.xy_logits.numpy()
        out[f"{p}_act"] = policy.act(depth_b, list(FINE_STEPS), np.array(TACTILE))
        out[f"{p}_select_action"] = policy.select_action(batch).numpy()
    return out


def _heightmap_outputs(depth_b: np.ndarray) -> dict[str, np.ndarray]:
    import torch

    from erra_hub.core.camera import CameraModel
    from erra_hub.policies.heightmap import HeightmapProjector

    with torch.no_grad():
        heightmap = HeightmapProjector()(torch.from_numpy(depth_b)[:, None]).numpy()
    points = CameraModel.nominal().backproject(depth_b[0], stride=4)
    return {"heightmap": heightmap, "points_stride4": points}


# ------------------------------------------------------------------------------------------ writing
def write_oracle() -> None:
    from erra_hub.sim.world import World
    from erra_hub.tasks import TASK_IDS

    world = World()
    try:
        traces = {}
        for task_id in TASK_IDS:
            traces[task_id] = oracle_trace(world, task_id)
            print(
                f"{task_id}: success={traces[task_id]['success']} primitives={traces[task_id]['primitives']}"
            )
    finally:
        world.close()
    ORACLE_TRACES.write_text(json.dumps(traces, indent=1) + "\n")


def write_scene() -> None:
    from erra_hub.sim.world import World

    world = World()
    try:
        np.savez_compressed(SCENE_DEPTH, depth_mm=render_scene_depth(world))
    finally:
        world.close()


def write_policies() -> None:
    np.savez_compressed(POLICIES, **policy_outputs())


def main(argv: list[str]) -> None:
    which = argv[0] if argv else "all"
    if which not in ("all", "oracle", "policies", "scene"):
        raise SystemExit(f"usage: regression_artifacts.py [all|oracle|policies|scene], got {which!r}")
    ARTIFACTS.mkdir(exist_ok=True)
    if which == "scene" or not SCENE_DEPTH.exists():
        write_scene()
    if which in ("all", "oracle"):
        write_oracle()
    if which in ("all", "policies"):
        write_policies()
    for path in sorted(ARTIFACTS.iterdir()):
        print(f"{path.relative_to(ARTIFACTS.parent.parent)}: {path.stat().st_size / 1024:.1f} KiB")


if __name__ == "__main__":
    main(sys.argv[1:])
