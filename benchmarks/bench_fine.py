"""Benchmark of the ``erra_fine`` policy on ``erra_hub/ErraSkill-v0``.

    python benchmarks/bench_fine.py --policy bc=outputs/fine_bc/checkpoints/last/pretrained_model \
        --policy dagger=outputs/fine_dagger/checkpoints/last/pretrained_model --episodes-per-skill 50 \
        --skip-throughput --out outputs/bench_fine

1. Per-skill success on test seeds (odd, ``erra_hub.core.seeds``): every test seed's skill episode is run
   twice from the same start state, once by the scripted oracle (``info["oracle_action"]``) and
   once by the policy (``act``, deterministic); grouped by action-language template.
2. Throughput: env-steps/s of the training stack (``GroupedSubprocVecEnv`` + ``VecErraFineObservation``)
   driven by the policy with 1 and 2 worker processes in the same run, and the share of a vector
   step spent in the policy's forward pass: ``--throughput-envs`` envs split over the processes
   (``erra-train-fine``'s ``GroupedSubprocVecEnv``), and one env per process (SB3's layout), both with
   ``continue_task`` as ``erra-train-fine`` sets it.
3. ``act`` latency on CPU (batch 1, one thread): p50 / p90.

Writes ``<out>/bench_fine.json`` and ``<out>/bench_fine.md``. ``--policy NAME=CHECKPOINT`` may be repeated: every
policy plays the same test seeds from the same start states, side by side with the oracle. Without it only
the oracle column (and an untrained policy for throughput and latency) is measured. Each failed episode is
kept with, per primitive, the policy's bins, the oracle's bins for that very state, the position error and
the distance to the nearest object the skill may act on (the diagnosis table).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import erra_hub  # noqa: F401  (registers the envs)
from erra_hub.core.actions import ACTION_NAMES, action_to_pose
from erra_hub.core.language import TEMPLATES, Skill, parse_step
from erra_hub.core.seeds import episode_seed
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

ENV_ID = "erra_hub/ErraSkill-v0"
SKILLS = [s for s in Skill if s != Skill.DONE]


def load_policy(path: str | None) -> ErraFinePolicy:
    if path is None:
        torch.manual_seed(0)
        return ErraFinePolicy(ErraFineConfig(device="cpu")).eval()
    from lerobot.configs import PreTrainedConfig

    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = "cpu"
    return ErraFinePolicy.from_pretrained(path, config=cfg).eval()


def run_skill(
    env: gym.Env, seed: int, policy: ErraFinePolicy | None, trace: list | None = None
) -> tuple[str, bool, float]:
    """One skill episode from test seed ``seed``; ``policy=None`` runs the oracle. Returns (text, success, return).

    With ``trace`` (a list) every primitive appends ``(policy bins, oracle bins)`` for the state the policy
    acted in: the oracle's label is the scripted skill's action for that very state (``info["oracle_action"]``).
    """
    obs, info = env.reset(seed=seed)
    text, done, ret = info["action_language"], False, 0.0
    while not done:
        if policy is None:
            action = info["oracle_action"]
        else:
            action = policy.act(
                obs["depth"][None],
                [obs["action_language"]],
                obs["tactile"],
                primitive_index=[obs["primitive_index"]],
            )[0]
        if trace is not None:
            trace.append(
                (
                    np.asarray(action).tolist(),
                    np.asarray(info["oracle_action"]).tolist(),
                    valid_targets_xy(env),
                    scene_objects_xy(env),
                )
            )
        obs, reward, term, trunc, info = env.step(action)
        ret += float(reward)
        done = term or trunc
    return text, bool(info["is_success"]), ret


def valid_targets_xy(env: gym.Env) -> list[list[float]]:
    """(x, y) of every object the current skill may act on (a grasp of "an object" takes any of them)."""
    ctx, world = env.unwrapped.ctx, env.unwrapped.world
    keys = [k for k in (ctx.target, *ctx.alternatives) if k is not None and k in world.objects]
    return [world.position(k)[:2].tolist() for k in dict.fromkeys(keys)]


def scene_objects_xy(env: gym.Env) -> list[tuple[str, str, float, float]]:
    """(class name, role, x, y) of every object in the scene: what a misplaced hand went to instead."""
    world = env.unwrapped.world
    return [(str(o.name), str(o.role), *map(float, world.position(k)[:2])) for k, o in world.objects.items()]


WENT_TO_M = 0.03  # a commanded (x, y) this close to an object's centre "went to" it


def primitive_errors(trace: list) -> list[dict]:
    """Per primitive: the policy's bins minus the oracle's, the commanded-position error in metres, and the
    distance from the commanded (x, y) to the nearest object the skill may act on."""
    rows = []
    for k, (a, o, valid, objects) in enumerate(trace):
        pa, po = action_to_pose(np.asarray(a)), action_to_pose(np.asarray(o))
        near = min((float(np.hypot(pa.x_m - x, pa.y_m - y)) for x, y in valid), default=None)
        dist, name, role = min(
            ((float(np.hypot(pa.x_m - x, pa.y_m - y)), n, r) for n, r, x, y in objects),
            default=(None, "", ""),
        )
        rows.append(
            {
                "primitive": k,
                "policy": a,
                "oracle": o,
                "d_bins": [int(x - y) for x, y in zip(a, o, strict=True)],
                "xy_error_m": float(np.hypot(pa.x_m - po.x_m, pa.y_m - po.y_m)),
                "z_error_m": float(pa.z_m - po.z_m),
                "nearest_valid_object_m": near,
                # the object (any role) nearest the commanded (x, y), when within WENT_TO_M of it
                "went_to": f"{name} ({role})" if dist is not None and dist < WENT_TO_M else None,
            }
        )
    return rows


def diagnosis(failures: list[dict]) -> dict:
    """Summary of the failed episodes of one skill: which coordinate was off, at which primitive."""
    if not failures:
        return {"failed": 0}
    prims = [p for f in failures for p in f["primitives"]]
    first = [f["primitives"][0] for f in failures]
    out = {"failed": len(failures)}
    for k in sorted({p["primitive"] for p in prims}):
        ps = [p for p in prims if p["primitive"] == k]
        near = [p["nearest_valid_object_m"] for p in ps if p["nearest_valid_object_m"] is not None]
        out[f"primitive_{k}"] = {
            "xy_error_m_median": float(np.median([p["xy_error_m"] for p in ps])),
            # the hand went to some valid object (within 3 cm) but not the oracle's one
            "share_at_another_valid_object": float(
                np.mean(
                    [
                        p["nearest_valid_object_m"] < 0.03 and p["xy_error_m"] > 0.03
                        for p in ps
                        if p["nearest_valid_object_m"] is not None
                    ]
                )
            )
            if near
            else None,
            **{
                f"share_{name}_off": float(np.mean([p["d_bins"][i] != 0 for p in ps]))
                for i, name in enumerate(ACTION_NAMES)
            },
        }
    # where the first primitive of the failures that missed the oracle's cell went (an object's class and role)
    went = [
        p.get("went_to") or "no object" for p in first if abs(p["d_bins"][0]) > 1 or abs(p["d_bins"][1]) > 1
    ]
    out["first_went_to"] = dict(sorted(Counter(went).items(), key=lambda kv: (-kv[1], kv[0])))
    # the first primitive alone decides most skills (where the hand goes down)
    out["first_xy_within_1_bin"] = float(
        np.mean([abs(p["d_bins"][0]) <= 1 and abs(p["d_bins"][1]) <= 1 for p in first])
    )
    return out


def per_skill_success(
    policies: dict[str, ErraFinePolicy], n_per_skill: int, max_seeds: int, env_kwargs: dict
) -> dict:
    """Every test seed's skill episode by the oracle, then by each named policy from the same start state."""
    from erra_hub.progress import Progress

    env = gym.make(ENV_ID, **env_kwargs)
    rows: dict[str, dict] = defaultdict(lambda: {"n": 0, "oracle": 0})
    per: dict[str, dict[str, dict]] = {
        name: defaultdict(lambda: {"ok": 0, "ret": 0.0, "failures": []}) for name in policies
    }
    bar = Progress(n_per_skill * len(SKILLS), "bench_fine skills", unit="ep")
    t0 = time.perf_counter()
    for i in range(max_seeds):
        seed = episode_seed("test", i)
        text, ok_oracle, _ = run_skill(env, seed, None)
        skill = parse_step(text).skill.value
        row = rows[skill]
        if row["n"] >= n_per_skill:
            continue
        row["n"] += 1
        row["oracle"] += ok_oracle
        for name, policy in policies.items():
            trace: list = []
            _, ok, ret = run_skill(env, seed, policy, trace)
            r = per[name][skill]
            r["ok"] += ok
            r["ret"] += ret
            if not ok:
                r["failures"].append({"seed": seed, "text": text, "primitives": primitive_errors(trace)})
        bar.update(1)
        if all(rows[s.value]["n"] >= n_per_skill for s in SKILLS):
            break
    bar.close()
    env.close()
    out = {}
    for s in SKILLS:
        r = rows[s.value]
        n = max(r["n"], 1)
        out[s.value] = {
            "template": TEMPLATES[s],
            "n": r["n"],
            "oracle_success": r["oracle"] / n,
            "policies": {
                name: {
                    "success": per[name][s.value]["ok"] / n,
                    "mean_return": per[name][s.value]["ret"] / n,
                    "diagnosis": diagnosis(per[name][s.value]["failures"]),
                    "failures": per[name][s.value]["failures"],
                }
                for name in policies
            },
        }
    return {"skills": out, "seeds_used": i + 1, "wall_s": time.perf_counter() - t0}


def throughput(policy: ErraFinePolicy, workers: int, envs: int, steps: int, env_kwargs: dict) -> dict:
    """Env-steps/s of the PPO rollout stack driven by ``policy``: ``envs`` envs in ``workers`` processes.

    ``erra-train-fine``'s vector env (``GroupedSubprocVecEnv``); with ``envs == workers`` it is SB3's
    ``SubprocVecEnv`` layout (one env per process).
    """
    from erra_hub.rl.vec_env import GroupedSubprocVecEnv
    from erra_hub.rl.vec_obs import DEPTH_OBS, TACTILE_OBS, TOKENS_OBS, VecErraFineObservation
    from erra_hub.rl.wrappers import make_skill_env

    thunks = [
        make_skill_env(ENV_ID, env_kwargs, rank=i, n_workers=envs, first_index=10**6) for i in range(envs)
    ]
    venv = VecErraFineObservation(GroupedSubprocVecEnv(thunks, n_workers=workers), policy.config)
    obs = venv.reset()
    net = policy.model
    t_policy, n = 0.0, 0
    t0 = time.perf_counter()
    while n < steps:
        tp = time.perf_counter()
        with torch.no_grad():
            out = net(
                torch.from_numpy(obs[DEPTH_OBS]),
                torch.from_numpy(obs[TOKENS_OBS]),
                torch.from_numpy(obs[TACTILE_OBS]),
            )
            actions = torch.stack([lg.argmax(1) for lg in net.split_logits(out.logits)], 1).numpy()
        t_policy += time.perf_counter() - tp
        obs, _, _, _ = venv.step(actions)
        n += envs
    wall = time.perf_counter() - t0
    venv.close()
    return {
        "workers": workers,
        "envs": envs,
        "continue_task": bool(env_kwargs.get("continue_task", False)),
        "env_steps": n,
        "wall_s": wall,
        "env_steps_per_s": n / wall,
        "policy_share": t_policy / wall,
    }


def act_latency(policy: ErraFinePolicy, n: int = 200) -> dict:
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=episode_seed("test", 0))
    env.close()
    depth, text, tactile = obs["depth"][None], [obs["action_language"]], obs["tactile"]
    k = [obs["primitive_index"]]
    for _ in range(10):
        policy.act(depth, text, tactile, primitive_index=k)
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        policy.act(depth, text, tactile, primitive_index=k)
        ts.append(time.perf_counter() - t)
    return {"p50_ms": 1e3 * float(np.median(ts)), "p90_ms": 1e3 * float(np.percentile(ts, 90)), "calls": n}


def markdown(report: dict) -> str:
    lines = ["# erra_fine on ErraSkill-v0 (test seeds)", "", f"Command: `{report['command']}`", ""]
    if "success" in report:
        skills = report["success"]["skills"]
        names = list(report.get("policies", {}))
        head = " | ".join(f"{n} | {n} / oracle" for n in names)
        lines += [
            f"| skill | template | n | oracle | {head} |",
            "|---|---|---|---|" + "---|---|" * len(names),
        ]
        for skill, r in skills.items():
            cells = []
            for n in names:
                p, o = r["policies"][n]["success"], r["oracle_success"]
                cells.append(f"{p:.2f} | {p / o:.2f}" if o else f"{p:.2f} | -")
            lines.append(
                f"| {skill} | {r['template']} | {r['n']} | {r['oracle_success']:.2f} | {' | '.join(cells)} |"
            )
        for n in names:
            rates = [r["policies"][n]["success"] for r in skills.values()]
            ratios = [
                r["policies"][n]["success"] / r["oracle_success"]
                for r in skills.values()
                if r["oracle_success"]
            ]
            lines += [
                "",
                f"{n}: mean success over skills {np.mean(rates):.3f}; lowest skill / oracle {min(ratios):.2f}",
            ]
        for n in names:
            lines += [
                "",
                f"{n}: failed episodes against the oracle's action for the same state, per primitive k: median",
                "commanded x/y error, the share that went to another valid object, and the share where each bin differs.",
                "",
                "| skill | failed | k | xy error (m) | at another valid object | x off | y off | z off | yaw off | close off |",
                "|---|---|---|---|---|---|---|---|---|---|",
            ]
            for skill, r in skills.items():
                diag = r["policies"][n]["diagnosis"]
                for key in sorted(k for k in diag if k.startswith("primitive_")):
                    d = diag[key]
                    shares = " | ".join(f"{d[f'share_{a}_off']:.2f}" for a in ACTION_NAMES)
                    other = (
                        "-"
                        if d["share_at_another_valid_object"] is None
                        else f"{d['share_at_another_valid_object']:.2f}"
                    )
                    lines.append(
                        f"| {skill} | {diag['failed']} | {key.split('_')[1]} | {d['xy_error_m_median']:.3f} | {other} | {shares} |"
                    )
        for n in names:
            lines += [
                "",
                f"{n}: where the first primitive of each failed episode that missed the oracle's cell by more than",
                f"one bin went: the object within {WENT_TO_M * 100:.0f} cm of the commanded (x, y), by class and role.",
                "",
                "| skill | went to (count) |",
                "|---|---|",
            ]
            for skill, r in skills.items():
                went = r["policies"][n]["diagnosis"].get("first_went_to")
                if went:
                    lines.append(f"| {skill} | {', '.join(f'{k}: {v}' for k, v in went.items())} |")
    if "throughput" in report:
        lines += [
            "",
            "| envs | worker processes | env-steps/s | policy share of step time |",
            "|---|---|---|---|",
        ]
        for t in report["throughput"]["runs"]:
            lines.append(
                f"| {t['envs']} | {t['workers']} | {t['env_steps_per_s']:.1f} | {t['policy_share']:.1%} |"
            )
        for label, speedup in report["throughput"]["speedup"].items():
            lines.append(f"\nSpeed-up 2 vs 1 worker processes, {label}: {speedup:.2f}x")
    if "latency" in report:
        lat = report["latency"]
        lines.append(
            f"\n`act` latency (CPU, batch 1, 1 thread): p50 {lat['p50_ms']:.2f} ms, p90 {lat['p90_ms']:.2f} ms"
        )
    return "\n".join(lines) + "\n"


def _script(argv: list[str] | None) -> str:
    """The script the command line ran (``bench_fine_ensemble.py`` runs this main too)."""
    script = Path(sys.argv[0]).resolve()
    if argv is None and script.suffix == ".py" and script.is_relative_to(Path(__file__).resolve().parents[1]):
        return str(script.relative_to(Path(__file__).resolve().parents[1]))
    return "benchmarks/bench_fine.py"


def _named_policy(text: str) -> tuple[str, str]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=CHECKPOINT, got {text!r}")
    return name, path


def main(argv: list[str] | None = None) -> int:
    import shlex

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--policy", type=_named_policy, action="append", default=[],
        help="NAME=CHECKPOINT (pretrained_model dir or repo id); repeat to compare policies on the same seeds",
    )  # fmt: skip
    ap.add_argument("--episodes-per-skill", type=int, default=20)
    ap.add_argument("--max-seeds", type=int, default=2000)
    ap.add_argument("--throughput-steps", type=int, default=640, help="env steps per measurement")
    ap.add_argument(
        "--throughput-envs", type=int, default=32, help="envs split over 1 and 2 worker processes (paper: 32)"
    )
    ap.add_argument("--skip-success", action="store_true")
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--env-kwargs", type=json.loads, default={})
    ap.add_argument("--out", default="outputs/bench_fine")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    policies = {name: load_policy(path) for name, path in args.policy}
    first = next(iter(policies.values()), None) or load_policy(None)
    report: dict = {
        "command": shlex.join(["python", _script(argv), *(sys.argv[1:] if argv is None else argv)]),
        "policies": dict(args.policy),
    }
    report["latency"] = act_latency(first)
    if not args.skip_throughput:
        runs, speedup = [], {}
        kwargs = {**args.env_kwargs, "continue_task": True}  # as erra-train-fine
        for envs in (args.throughput_envs, None):  # n envs in 1 and 2 processes; one env per process
            pair = [throughput(first, w, envs or w, args.throughput_steps, kwargs) for w in (1, 2)]
            label = f"{envs} envs" if envs else "1 env per process"
            speedup[label] = pair[1]["env_steps_per_s"] / pair[0]["env_steps_per_s"]
            runs += pair
        report["throughput"] = {"runs": runs, "speedup": speedup}
    if not args.skip_success:
        report["success"] = per_skill_success(
            policies, args.episodes_per_skill, args.max_seeds, args.env_kwargs
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_fine.json").write_text(json.dumps(report, indent=2))
    (out / "bench_fine.md").write_text(markdown(report))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
