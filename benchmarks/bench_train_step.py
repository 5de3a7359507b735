"""Seconds per training step of the planner or the motor policy, this tree against a baseline tree, side by
side (not a test).

    python benchmarks/bench_train_step.py --baseline-tree ../erra_before [--policy coarse|fine]
        [--recipe recipes/quickstart.yaml] [--baseline-recipe ../erra_before/recipes/quickstart.yaml]
        [--steps 30] [--reps 3] [--threads 1] [--out outputs/bench_train_step]

``--baseline-recipe`` (default: ``--recipe``) lets the baseline tree train with its own settings, so a change of
the recipe is measured with the code beside it.

One step is what ``lerobot-train`` does per batch minus the data loading (the profiles put the loader at a
tenth of a step, in its own process): ``policy.forward`` on a batch of the recipe's size, ``backward``, the
policy's optimizer preset's ``step``. ``--policy coarse`` (default): the planner of the recipe's
``train_coarse.args`` (``policy.*``), with instructions and steps of the tasks' kind (``PAIRS``) and random
depth in the camera's range. ``--policy fine``: the motor policy of ``train_fine.bc_args``, with random
action-language steps (every step but "Done"), a table-like depth with random boxes on it, random tactile bits and random
action bins. Each in a fresh process per tree and repetition (the trees alternate, so a busy machine slows
both alike). A worker
also prints the loss and the gradient norm of its first step from a fixed seed: where both trees build the
same network, equal numbers mean the change kept the computation.

Writes ``<out>/bench_train_step.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]


def policy_kwargs(recipe: Path, side: str = "coarse") -> tuple[dict, int]:
    """The recipe's ``policy.*`` training arguments of one side as config keyword arguments, and its batch size."""
    import yaml

    stage = yaml.safe_load(recipe.read_text())["train_coarse" if side == "coarse" else "train_fine"]
    args = stage["args"] if side == "coarse" else (stage.get("bc_args") or {})
    kwargs = {}
    for key, value in args.items():
        if not key.startswith("policy.") or key in ("policy.device", "policy.push_to_hub"):
            continue
        if isinstance(value, str) and value.startswith("["):
            value = json.loads(value)
        kwargs[key.removeprefix("policy.")] = value
    return kwargs, int(args.get("batch_size", 32))


PAIRS = [  # (instruction, next step) as in the coarse pairs; their lengths set the sequence lengths
    ("Put the apple into the drawer", "Open the drawer"),
    ("Put the apple into the drawer", "Place the apple into the drawer"),
    ("Cut the banana with the knife", "Grasp the knife"),
    ("Cut the banana with the knife", "Cut the banana"),
    ("Clean the table", "Grasp an object"),
    ("Clean the table", "Place the object into the bin"),
    ("Pick all the round objects and put them in the box", "Grasp a round object"),
    ("Close the drawer", "Done"),
]


def coarse_policy_and_batch(kwargs: dict, batch_size: int):
    import random

    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature

    from erra_hub.core.constants import DEPTH_KEY, NEXT_STEP_KEY, PLAN_KEY, STATE_KEY
    from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig
    from erra_hub.policies.erra_coarse.modeling_erra_coarse import ErraCoarsePolicy

    inputs = {
        DEPTH_KEY: PolicyFeature(FeatureType.VISUAL, (1, 240, 320)),
        STATE_KEY: PolicyFeature(FeatureType.STATE, (1,)),
    }
    policy = ErraCoarsePolicy(ErraCoarseConfig(device="cpu", input_features=inputs, **kwargs))
    rng = random.Random(0)
    chosen = [rng.choice(PAIRS) for _ in range(batch_size)]
    batch = {
        "task": [c[0] for c in chosen],
        DEPTH_KEY: torch.rand(batch_size, 1, 240, 320, generator=torch.Generator().manual_seed(0)) * 0.8
        + 0.5,
        STATE_KEY: torch.randint(0, 2, (batch_size, 1), generator=torch.Generator().manual_seed(1)).float(),
        NEXT_STEP_KEY: [c[1] for c in chosen],
        PLAN_KEY: [c[1] for c in chosen],
    }
    return policy, batch


def fine_policy_and_batch(kwargs: dict, batch_size: int):
    import random

    import torch

    from erra_hub.core.actions import ACTION_NVEC
    from erra_hub.core.constants import ACTION_LANGUAGE_KEY, DEPTH_KEY, STATE_KEY
    from erra_hub.core.language import DONE, all_steps
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    policy = ErraFinePolicy(ErraFineConfig(device="cpu", **kwargs))
    steps = [s for s in all_steps() if s != DONE]  # what the motor policy executes
    rng = random.Random(0)
    g = torch.Generator().manual_seed(0)
    depth = torch.full((batch_size, 1, 240, 320), 1.0)  # the table, with a box per image where objects stand
    for i in range(batch_size):
        r, c = (int(v) for v in torch.randint(60, 180, (2,), generator=g))
        depth[i, 0, r - 15 : r + 15, c - 15 : c + 15] -= 0.05
    batch = {
        DEPTH_KEY: depth,
        STATE_KEY: torch.randint(0, 2, (batch_size, 1), generator=torch.Generator().manual_seed(1)).float(),
        ACTION_LANGUAGE_KEY: [rng.choice(steps) for _ in range(batch_size)],
        "action": torch.stack(
            [torch.randint(0, n, (batch_size,), generator=g) for n in ACTION_NVEC], 1
        ).float(),
    }
    return policy, batch


def worker(side: str, kwargs: dict, batch_size: int, steps: int, threads: int) -> dict:
    import torch

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    make = coarse_policy_and_batch if side == "coarse" else fine_policy_and_batch
    policy, batch = make(kwargs, batch_size)
    cfg = policy.config
    optimizer = cfg.get_optimizer_preset().build(policy.get_optim_params())
    policy.train()
    first = {}

    def step() -> None:
        loss, _ = policy.forward(batch)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(policy.get_optim_params(), cfg.optimizer_grad_clip_norm)
        if not first:
            first.update(loss=float(loss), grad_norm=float(norm))
        optimizer.step()
        optimizer.zero_grad()

    for _ in range(5):  # warm-up: allocator, MiniLM cache of the word-dropout variants
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return {"s_per_step": (time.perf_counter() - t0) / steps, **first}


def run_tree(tree: Path, python: str, recipe: Path, steps: int, threads: int, side: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": str(threads), "HF_HUB_OFFLINE": "1"}
    cmd = [
        python,
        str(HERE),
        "--worker",
        str(recipe.resolve()),
        "--policy",
        side,
        "--steps",
        str(steps),
        "--threads",
        str(threads),
    ]
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"worker in {tree} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline-tree", type=Path, help="a checkout of the code to compare against")
    ap.add_argument("--baseline-python", default=sys.executable)
    ap.add_argument(
        "--policy", choices=("coarse", "fine"), default="coarse", help="which side's training step"
    )
    ap.add_argument("--recipe", type=Path, default=ROOT / "recipes" / "quickstart.yaml")
    ap.add_argument(
        "--baseline-recipe", type=Path, help="the recipe the baseline tree trains with (default: --recipe)"
    )
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_train_step"))
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker is not None:
        kwargs, batch = policy_kwargs(a.worker, a.policy)
        print(json.dumps(worker(a.policy, kwargs, batch, a.steps, a.threads)))
        return 0
    if a.steps < 1 or a.reps < 1:
        ap.error("--steps and --reps must be >= 1")
    if not a.recipe.is_file():
        ap.error(f"no recipe at {a.recipe}")
    recipes = {"this tree": a.recipe, "baseline": a.baseline_recipe or a.recipe}
    if not recipes["baseline"].is_file():
        ap.error(f"no recipe at {recipes['baseline']}")
    trees = {"this tree": (ROOT, sys.executable)}
    if a.baseline_tree is not None:
        if not (a.baseline_tree / "erra_hub").is_dir():
            ap.error(f"--baseline-tree {a.baseline_tree} holds no erra_hub/ package")
        trees["baseline"] = (a.baseline_tree.resolve(), a.baseline_python)
    load = [os.getloadavg()[0]]
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    for rep in range(a.reps):
        for name, (tree, python) in trees.items():
            r = run_tree(tree, python, recipes[name], a.steps, a.threads, a.policy)
            runs[name].append(r)
            print(f"[progress] rep {rep + 1}/{a.reps} {name}: {r['s_per_step']:.4f} s/step", flush=True)
    load.append(os.getloadavg()[0])
    med = {name: statistics.median(r["s_per_step"] for r in rs) for name, rs in runs.items()}
    result = {
        "command": "python benchmarks/bench_train_step.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
        "load_average_1min_before_after": load,
        "recipe": str(a.recipe),
        "baseline_recipe": str(recipes["baseline"]) if "baseline" in trees else None,
        "policy": a.policy,
        "threads": a.threads,
        "median_s_per_step": med,
        "first_step": {name: {k: rs[0][k] for k in ("loss", "grad_norm")} for name, rs in runs.items()},
        "runs": runs,
    }
    if "baseline" in med:
        result["speedup"] = med["baseline"] / med["this tree"]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "bench_train_step.json").write_text(json.dumps(result, indent=1))
    what = (
        ("Planner", "train_coarse args") if a.policy == "coarse" else ("Motor policy", "train_fine bc_args")
    )
    lines = [
        f"# {what[0]} training step, side by side",
        "",
        f"Command: `{result['command']}`  ",
        f"Machine: {result['machine']}; load average before/after: {load}; {a.threads} torch thread(s); "
        f"the {what[0].lower()} of `{a.recipe}`'s {what[1]}"
        + (f" (the baseline tree: `{recipes['baseline']}`'s)" if recipes["baseline"] != a.recipe else "")
        + ". Trees alternate, one fresh process per run.",
        "",
        "| tree | s per step (median) | first-step loss | first-step grad norm |",
        "|---|---|---|---|",
    ]
    for name in trees:
        f = result["first_step"][name]
        lines.append(f"| {name} | {med[name]:.4f} | {f['loss']:.6f} | {f['grad_norm']:.6f} |")
    if "speedup" in result:
        lines += ["", f"Speed-up: {result['speedup']:.2f}x."]
    (a.out / "bench_train_step.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())  # the worker imports erra_hub from PYTHONPATH: its tree
