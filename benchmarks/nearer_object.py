"""Do the indefinite grasps fail where another object lies nearer the robot? (an analysis, not a test)

    python benchmarks/nearer_object.py --bench outputs/bench_fine/bench_fine.json --out outputs/nearer_object

"Grasp a round object" and "Grasp an object" may take any object of their kind on the table, and the scripted
skill takes the one nearest the robot (``erra_hub.tasks.skills.resolve_target``), so every label of those skills
is also a lesson in "nearer is better". This replays the start state of each test seed that ``bench_fine.py``
ran for those skills (``env.reset`` only: no policy, no physics beyond the reset) and splits its episodes, per
policy of the bench, by whether an object the skill may not act on lies nearer the robot (the base, at the
origin) than every valid one; a failed first primitive is also checked for where it went: to that nearest
non-valid object or elsewhere.

Writes ``<out>/nearer_object.json`` and ``.md``. The bench file must come from the same world version: the
seeds' scenes are rebuilt, and their skills are checked against the bench's.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import erra_hub  # noqa: F401  (registers the envs)
from erra_hub.core.actions import action_to_pose
from erra_hub.core.language import Skill, parse_step
from erra_hub.core.seeds import episode_seed

ENV_ID = "erra_hub/ErraSkill-v0"
SKILLS = (Skill.GRASP_ROUND.value, Skill.GRASP_OBJECT.value)
WENT_TO_M = 0.03  # as bench_fine.py: a commanded (x, y) this close to an object's centre went to it


def start_state(env: gym.Env) -> dict:
    """The valid objects and the others on the table, with their distances to the robot's base."""
    ctx, world = env.unwrapped.ctx, env.unwrapped.world
    valid = [
        k for k in dict.fromkeys((ctx.target, *ctx.alternatives)) if k is not None and k in world.objects
    ]
    others = [k for k in world.objects if k not in valid and world.on_table(k)]
    xy = {k: world.position(k)[:2] for k in (*valid, *others)}
    dist = {k: float(np.linalg.norm(v)) for k, v in xy.items()}
    nearest_other = min(others, key=lambda k: dist[k]) if others else None
    return {
        "valid": valid,
        "others": others,
        "xy": {k: v.tolist() for k, v in xy.items()},
        "nearest_valid_m": min(dist[k] for k in valid),
        "nearest_other": nearest_other,
        "nearest_other_m": dist[nearest_other] if nearest_other else None,
        "other_nearer": bool(nearest_other and dist[nearest_other] < min(dist[k] for k in valid)),
        "names": {k: str(world.objects[k].name) for k in xy},
    }


def went_to(state: dict, bins: list[int]) -> str | None:
    pose = action_to_pose(np.asarray(bins))
    xy = np.array([pose.x_m, pose.y_m])
    near = [k for k, v in state["xy"].items() if np.linalg.norm(xy - np.asarray(v)) <= WENT_TO_M]
    return min(near, key=lambda k: np.linalg.norm(xy - np.asarray(state["xy"][k]))) if near else None


def analyse(bench: dict) -> dict:
    skills = bench["success"]["skills"]
    policies = list(bench["policies"])
    failed = {
        (s, p): {f["seed"]: f for f in skills[s]["policies"][p]["failures"]} for s in SKILLS for p in policies
    }
    env = gym.make(ENV_ID)
    episodes: dict[str, list] = {s: [] for s in SKILLS}
    for i in range(int(bench["success"]["seeds_used"])):
        seed = episode_seed("test", i)
        _, info = env.reset(seed=seed)
        skill = parse_step(info["action_language"]).skill.value
        if skill not in SKILLS or len(episodes[skill]) >= skills[skill]["n"]:
            continue
        state = start_state(env)
        row = {
            "seed": seed,
            "n_valid": len(state["valid"]),
            **{k: state[k] for k in ("nearest_valid_m", "nearest_other_m", "other_nearer")},
        }
        for p in policies:
            f = failed[(skill, p)].get(seed)
            row[p] = None
            if f is not None:
                key = went_to(state, f["primitives"][0]["policy"])
                row[p] = {
                    "went_to": state["names"].get(key, "no object") if key else "no object",
                    "to_nearest_other": key is not None and key == state["nearest_other"],
                }
        episodes[skill].append(row)
    env.close()
    for s in SKILLS:
        if len(episodes[s]) != skills[s]["n"]:
            raise SystemExit(
                f"{s}: {len(episodes[s])} test episodes rebuilt against the bench's {skills[s]['n']}: "
                "another world version?"
            )
        for p in policies:
            if sum(r[p] is not None for r in episodes[s]) != len(failed[(s, p)]):
                raise SystemExit(f"{s}, {p}: the bench's failed seeds are not among the rebuilt episodes")
    summary = {}
    for s in SKILLS:
        summary[s] = {}
        for p in policies:
            rows = episodes[s]
            cell = {}
            for label, sel in (("other nearer", True), ("valid nearest", False)):
                group = [r for r in rows if r["other_nearer"] is sel]
                cell[label] = {"episodes": len(group), "failed": sum(r[p] is not None for r in group)}
            fails = [r[p] for r in rows if r[p] is not None]
            cell["failed_to_nearest_other"] = sum(f["to_nearest_other"] for f in fails)
            cell["failed"] = len(fails)
            summary[s][p] = cell
    return {"policies": policies, "summary": summary, "episodes": episodes}


def markdown(report: dict) -> str:
    lines = [
        "# Indefinite grasps: failures where another object lies nearer the robot",
        "",
        f"Command: `{report['command']}`  ",
        f"Bench: `{report['bench']}` (its command: `{report['bench_command']}`)",
        "",
        "Per skill and policy: the test episodes whose start state has an object the skill may not act on nearer"
        " the robot than every valid object, and the others; how many of each failed; of the failures, how many"
        " first primitives went to that nearest non-valid object.",
        "",
        "| skill | policy | other nearer: failed / episodes | valid nearest: failed / episodes "
        "| failures that went to the nearest non-valid object |",
        "|---|---|---|---|---|",
    ]
    for s, per in report["summary"].items():
        for p, c in per.items():
            a, b = c["other nearer"], c["valid nearest"]
            lines.append(
                f"| {s} | {p} | {a['failed']} / {a['episodes']} | {b['failed']} / {b['episodes']} "
                f"| {c['failed_to_nearest_other']} / {c['failed']} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bench", type=Path, required=True, help="a bench_fine.json with per-skill success")
    ap.add_argument("--out", type=Path, default=Path("outputs/nearer_object"))
    args = ap.parse_args(argv)
    if not args.bench.is_file():
        raise SystemExit(f"--bench {args.bench}: no such file")
    bench = json.loads(args.bench.read_text())
    if "success" not in bench:
        raise SystemExit(
            f"--bench {args.bench}: no per-skill success in it (run bench_fine.py without --skip-success)"
        )
    report = {
        "command": shlex.join(
            ["python", "benchmarks/nearer_object.py", *(sys.argv[1:] if argv is None else argv)]
        ),
        "bench": str(args.bench),
        "bench_command": bench.get("command", ""),
        **analyse(bench),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "nearer_object.json").write_text(json.dumps(report, indent=1))
    (args.out / "nearer_object.md").write_text(markdown(report))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
