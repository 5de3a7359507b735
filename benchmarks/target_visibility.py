"""How much of a skill's target the depth camera sees at the skill's first observation, with the arm where it is.

    python benchmarks/target_visibility.py --skills cut,grasp_round --episodes-per-skill 50 \
        --mark 93,235,333 --out outputs/target_visibility

For the test seeds of ``erra_hub/ErraSkill-v0`` (the seeds ``bench_fine.py`` plays, in its order), the target
object's pixels in the camera's segmentation image as the episode starts, divided by its pixels in the same
scene with the arm turned away and the held object taken out of view (rendered only: nothing is stepped, and
both are put back). 1.0: nothing of the robot hides the target; 0: the arm or what it holds hides all of it.
``--mark SEEDS`` lists those seeds apart (e.g. the test seeds that every policy fails). ``--primitive K``
measures before the skill's primitive K instead, after the scripted skill's first K (the cut of 7bde1ef, reverted,
began by withdrawing the knife: ``--primitive 1`` measured its target before the blade came down).

Writes ``<out>/target_visibility.json`` and ``<out>/target_visibility.md``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections import defaultdict
from pathlib import Path

import gymnasium as gym
import numpy as np
import pybullet as p

import erra_hub  # noqa: F401  (registers the envs)
from erra_hub.core.language import Skill, parse_step
from erra_hub.core.seeds import episode_seed
from erra_hub.sim.robot import ARM_JOINTS

ENV_ID = "erra_hub/ErraSkill-v0"


def _segmentation(world) -> np.ndarray:
    cam = world.camera
    out = p.getCameraImage(
        cam.width, cam.height, cam.view, cam.proj, renderer=p.ER_TINY_RENDERER, physicsClientId=world.client
    )
    return np.asarray(out[4]).reshape(cam.height, cam.width)


def visibility(world, target: str) -> float:
    """Share of ``target``'s unoccluded pixels that the camera sees with the robot where it is."""
    c, robot, body = world.client, world.robot, world.objects[target].body
    seen = int((_segmentation(world) == body).sum())
    joints = [p.getJointState(robot.body, j, physicsClientId=c)[0] for j in ARM_JOINTS]
    held = world.held_key()
    held_pose = p.getBasePositionAndOrientation(world.objects[held].body, physicsClientId=c) if held else None
    try:
        p.resetJointState(robot.body, ARM_JOINTS[0], joints[0] + np.pi, physicsClientId=c)
        if held:
            p.resetBasePositionAndOrientation(
                world.objects[held].body, (0, 0, -2), (0, 0, 0, 1), physicsClientId=c
            )
        free = int((_segmentation(world) == body).sum())
    finally:
        for j, q in zip(ARM_JOINTS, joints, strict=True):
            p.resetJointState(robot.body, j, q, physicsClientId=c)
        if held:
            p.resetBasePositionAndOrientation(world.objects[held].body, *held_pose, physicsClientId=c)
    return seen / free if free else float("nan")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skills", default="cut,grasp_round", help="comma-separated Skill values")
    ap.add_argument("--episodes-per-skill", type=int, default=50)
    ap.add_argument("--max-seeds", type=int, default=2000)
    ap.add_argument("--mark", default="", help="comma-separated test seeds to list apart")
    ap.add_argument("--primitive", type=int, default=0, help="measure before this primitive of the skill")
    ap.add_argument("--out", default="outputs/target_visibility")
    args = ap.parse_args(argv)
    if args.primitive < 0:
        ap.error(f"--primitive must be >= 0, got {args.primitive}")
    valid = {s.value for s in Skill}
    skills = [s for s in args.skills.split(",") if s]
    if not skills or any(s not in valid for s in skills):
        ap.error(f"--skills takes values of {sorted(valid)}, got {args.skills!r}")
    marked = {int(s) for s in args.mark.split(",") if s.strip()}
    env = gym.make(ENV_ID)
    rows: dict[str, list[dict]] = defaultdict(list)
    for i in range(args.max_seeds):
        seed = episode_seed("test", i)
        _, info = env.reset(seed=seed)
        skill = parse_step(info["action_language"]).skill.value
        if skill not in skills or len(rows[skill]) >= args.episodes_per_skill:
            continue
        u = env.unwrapped
        if args.primitive >= u.ctx.step.length:
            ap.error(f"--primitive {args.primitive}: {skill!r} has {u.ctx.step.length} primitives")
        terminated = truncated = False
        for _ in range(args.primitive):  # the scripted skill's first primitives
            _, _, terminated, truncated, info = env.step(info["oracle_action"])
        target = u.ctx.target
        if target is not None and not (terminated or truncated):
            rows[skill].append(
                {"seed": seed, "text": info["action_language"], "visibility": visibility(u.world, target)}
            )
        if all(len(rows[s]) >= args.episodes_per_skill for s in skills):
            break
    env.close()
    summary = {}
    for skill in skills:
        v = np.array([r["visibility"] for r in rows[skill]])
        m = np.array([r["seed"] in marked for r in rows[skill]])
        summary[skill] = {
            "n": len(v),
            "mean_visibility": float(np.nanmean(v)) if len(v) else None,
            "share_below_half": float(np.mean(v < 0.5)) if len(v) else None,
            "marked_mean_visibility": float(np.nanmean(v[m])) if m.any() else None,
            "others_mean_visibility": float(np.nanmean(v[~m])) if (~m).any() else None,
        }
    result = {
        "command": "python benchmarks/target_visibility.py "
        + shlex.join(sys.argv[1:] if argv is None else argv),
        "summary": summary,
        "episodes": dict(rows),
    }
    lines = [
        "# How much of the target the camera sees at a skill's first observation"
        if not args.primitive
        else f"# How much of the target the camera sees before a skill's primitive {args.primitive} "
        f"(after the scripted skill's first {args.primitive})",
        "",
        f"Command: `{result['command']}`",
        "",
        "| skill | n | mean visibility | share below 0.5 | marked seeds: mean | others: mean |",
        "|---|---|---|---|---|---|",
    ]

    def f(x):
        return "-" if x is None else f"{x:.2f}"

    for skill, s in summary.items():
        lines.append(
            f"| {skill} | {s['n']} | {f(s['mean_visibility'])} | {f(s['share_below_half'])} | "
            f"{f(s['marked_mean_visibility'])} | {f(s['others_mean_visibility'])} |"
        )
    lines += ["", "Marked seeds:", ""]
    lines += [
        f"- {r['seed']} ({skill}, {r['text']!r}): {r['visibility']:.2f}"
        for skill in skills
        for r in rows[skill]
        if r["seed"] in marked
    ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "target_visibility.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "target_visibility.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
