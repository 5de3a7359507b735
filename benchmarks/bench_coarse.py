"""Benchmark of the ``erra_coarse`` planner.

    python benchmarks/bench_coarse.py --dataset-root DIR --repo-id lab/erra-coarse-pairs --out outputs/bench_coarse
    python benchmarks/bench_coarse.py --synthetic 200 --out outputs/bench_coarse_synthetic   # no dataset needed
    python benchmarks/bench_coarse.py --latency-only --out outputs/bench_coarse_latency
    # the quickstart's planner settings, a separate test-split dataset, erra taken from a trained checkpoint:
    python benchmarks/bench_coarse.py --dataset-root outputs/quickstart/data/erra-coarse-pairs \
        --test-root TEST_ROOT --steps 2500 --set image_crop='[0.17,0.12,0.58,0.76]' \
        --erra-checkpoint outputs/quickstart/train_coarse/checkpoints/last/pretrained_model --out OUT

1. Trains the ``tiny`` planner the LeRobot way (``lerobot-train``'s ``train()`` with erra-train-coarse's
   defaults: train split, ``--epochs`` epochs) for each variant: ``erra`` (next step), ``no_touch``
   (``use_tactile=false``) and ``infer_all`` (whole plan), and records the training wall time.
2. Evaluates on the test split (test seeds): next-step exact match per task and per label (greedy and
   grammar-constrained), the no-touch drop per label, and for Infer-all the whole-plan exact match
   from each episode's first observation, per family.
3. Latency per decision (batch 1, CPU, ``predict_next_step``): p50/p95 and resident memory of the trained
   ``tiny`` planner and of random-weight planners with T5-small and T5-base-sized backbones (built from
   ``T5Config``, CLIP ViT-B/32-sized vision tower; no download), each measured in a fresh process.

Writes ``<out>/bench_coarse.json`` and ``<out>/bench_coarse.md``. ``--synthetic N`` runs everything on
``erra_hub.policies.erra_coarse.synthetic`` data (a smoke test of the pipeline, not ERRA's numbers).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
import yaml

from erra_hub.core.constants import DEPTH_KEY, FAMILY_KEY, NEXT_STEP_KEY, PLAN_KEY, STATE_KEY, TASK_ID_KEY

VARIANTS = {
    "erra": {},
    "no_touch": {"use_tactile": False},
    "infer_all": {"plan_mode": "infer_all"},
}
# Backbone sizes for latency; T5 sizes follow the public t5-small / t5-base (v1.1 lm-adapt) configs.
SIZES = {
    "t5-small": {"d_model": 512, "d_kv": 64, "d_ff": 1024, "num_layers": 8, "num_heads": 6},
    "t5-base": {"d_model": 768, "d_kv": 64, "d_ff": 2048, "num_layers": 12, "num_heads": 12},
}
T5_VOCAB = 32128


# ------------------------------------------------------------------------------------------ training


def train_variant(name: str, repo_id: str, root: Path, out: Path, args) -> tuple[Path, float]:
    """Trains one variant through lerobot-train; returns (checkpoint dir, wall seconds)."""
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.scripts.lerobot_train import train

    from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig
    from erra_hub.scripts.erra_train_coarse import apply_erra_defaults

    defaults = {"device": "cpu", "backbone": "tiny", "image_encoder": "tiny", "num_epochs": args.epochs}
    policy = ErraCoarseConfig(**{**defaults, **args.policy_overrides, **VARIANTS[name]})
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id=repo_id, root=str(root)),
        policy=policy,
        output_dir=out / "train" / name,
        batch_size=args.batch_size,
        num_workers=args.num_workers,
        log_freq=100,
        save_freq=0,
        seed=0,
        **({"steps": args.steps} if args.steps else {}),
    )
    apply_erra_defaults(cfg, argv=["--steps"] if args.steps else [])
    shutil.rmtree(cfg.output_dir, ignore_errors=True)  # lerobot-train refuses an existing output dir
    saved_argv, sys.argv = sys.argv, [sys.argv[0]]  # train() re-reads CLI path flags
    start = time.perf_counter()
    try:
        train(cfg)
    finally:
        sys.argv = saved_argv
    return out / "train" / name / "checkpoints" / "last" / "pretrained_model", time.perf_counter() - start


# ------------------------------------------------------------------------------------------ evaluation


def test_frames(repo_id: str, root: Path):
    """The test-split frames (dataset order), as LeRobot returns them (depth in mm)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from erra_hub.scripts.erra_train_coarse import split_episodes

    episodes = split_episodes(root, "test")
    if not episodes:
        raise SystemExit(f"{root} has no 'test' split episodes")
    ds = LeRobotDataset(repo_id, root=root, episodes=episodes)
    return [ds[i] for i in range(len(ds))]


def predict(policy, frames, constrained: bool, batch: int = 64, pre=None) -> list[str]:
    out = []
    for i in range(0, len(frames), batch):
        chunk = frames[i : i + batch]
        b = {
            "task": [f["task"] for f in chunk],
            DEPTH_KEY: torch.stack([f[DEPTH_KEY] for f in chunk]),
            STATE_KEY: torch.stack([f[STATE_KEY].reshape(1) for f in chunk]),
        }
        out.extend(policy.generate_text_batch(pre(b) if pre is not None else b, constrained=constrained))
    return out


def accuracy_table(frames, predicted, label_key: str, group_key: str) -> dict[str, dict]:
    hits: dict[str, list[bool]] = defaultdict(list)
    for f, p in zip(frames, predicted, strict=True):
        hits[str(f[group_key])].append(p == f[label_key])
        hits["all"].append(p == f[label_key])
    return {k: {"accuracy": float(np.mean(v)), "n": len(v)} for k, v in sorted(hits.items())}


def evaluate(name: str, ckpt: Path, frames) -> dict:
    from erra_hub.policies.loading import load_coarse_with_preprocessor

    policy, pre, _ = load_coarse_with_preprocessor(ckpt)
    policy.eval()
    result: dict = {}
    if name == "infer_all":
        first = [f for f in frames if int(f["frame_index"]) == 0]
        for mode, constrained in (("greedy", False), ("constrained", True)):
            pred = predict(policy, first, constrained, pre=pre)
            result[mode] = {"plan_exact_match_per_family": accuracy_table(first, pred, PLAN_KEY, FAMILY_KEY)}
        return result
    for mode, constrained in (("greedy", False), ("constrained", True)):
        pred = predict(policy, frames, constrained, pre=pre)
        result[mode] = {
            "per_task": accuracy_table(frames, pred, NEXT_STEP_KEY, TASK_ID_KEY),
            "per_label": accuracy_table(frames, pred, NEXT_STEP_KEY, NEXT_STEP_KEY),
        }
    return result


# ------------------------------------------------------------------------------------------ latency


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def latency_worker(spec: str, threads: int, n: int) -> dict:
    """Runs in a fresh process: builds the planner ``spec`` and times ``predict_next_step`` at batch 1."""
    torch.set_num_threads(threads)
    from lerobot.configs.types import FeatureType, PolicyFeature

    from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig
    from erra_hub.policies.erra_coarse.modeling_erra_coarse import ErraCoarsePolicy
    from erra_hub.policies.erra_coarse.tokenization_erra_coarse import build_tiny_tokenizer

    rss0 = _rss_mb()
    inputs = {
        DEPTH_KEY: PolicyFeature(FeatureType.VISUAL, (1, 240, 320)),
        STATE_KEY: PolicyFeature(FeatureType.STATE, (1,)),
    }
    torch.manual_seed(0)
    if spec == "tiny-random":
        policy = ErraCoarsePolicy(
            ErraCoarseConfig(device="cpu", backbone="tiny", image_encoder="tiny", input_features=inputs)
        )
    elif spec in SIZES:
        from transformers import CLIPVisionConfig, CLIPVisionModel, T5Config, T5ForConditionalGeneration

        tmp = Path(tempfile.mkdtemp())  # removed at exit (a T5-base-sized backbone is over 1 GB)
        import atexit

        atexit.register(shutil.rmtree, tmp, ignore_errors=True)
        tok = build_tiny_tokenizer()  # ids < 200 of a T5-sized vocabulary: same compute, no download
        T5ForConditionalGeneration(
            T5Config(
                vocab_size=T5_VOCAB,
                feed_forward_proj="gated-gelu",
                tie_word_embeddings=False,
                decoder_start_token_id=0,
                **SIZES[spec],
            )
        ).save_pretrained(tmp / "t5")
        tok.save_pretrained(tmp / "t5")
        CLIPVisionModel(CLIPVisionConfig()).save_pretrained(tmp / "clip")  # defaults = ViT-B/32, 224 px
        policy = ErraCoarsePolicy(
            ErraCoarseConfig(
                device="cpu", backbone=str(tmp / "t5"), image_encoder=str(tmp / "clip"), input_features=inputs
            )
        )
    else:
        policy = ErraCoarsePolicy.from_pretrained(spec)
    policy.eval()
    n_params = sum(p.numel() for p in policy.parameters())
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.6, 1.3, (1, 240, 320)).astype(np.float32)
    instructions = [
        "Please put the cosmetic into the drawer",
        "Please cut the apple",
        "Please clean the table",
    ]
    # random-weight backbones emit arbitrary tokens: constrain them so every decision is one valid step
    constrained = spec in SIZES or spec == "tiny-random"
    times, cpu_times, outputs = [], [], []
    for i in range(n + 5):
        start, cpu_start = time.perf_counter(), time.process_time()
        out = policy.predict_next_step([instructions[i % 3]], depth, [i % 2], constrained=constrained)
        if i >= 5:  # warm-up
            times.append(time.perf_counter() - start)
            cpu_times.append(time.process_time() - cpu_start)
            outputs.append(out[0])
    ms, cpu_ms = np.array(times) * 1000, np.array(cpu_times) * 1000
    cold = {}
    language_model = getattr(policy.model, "language_model", None)
    if language_model is not None:  # backbone=minilm caches an instruction's states: time the first call too
        cold_times = []
        for i in range(n):
            language_model.clear_cache()
            start = time.perf_counter()
            policy.predict_next_step([instructions[i % 3]], depth, [i % 2], constrained=constrained)
            cold_times.append(time.perf_counter() - start)
        cold_ms = np.array(cold_times) * 1000
        cold = {
            "cold_p50_ms": float(np.percentile(cold_ms, 50)),
            "cold_p95_ms": float(np.percentile(cold_ms, 95)),
        }
    return {
        **cold,
        "spec": spec,
        "threads": threads,
        "decoding": "constrained" if constrained else "greedy",
        "p50_ms": float(np.percentile(ms, 50)),
        "p95_ms": float(np.percentile(ms, 95)),
        # CPU time of this process per decision: the wall time on an otherwise idle core (one thread)
        "cpu_p50_ms": float(np.percentile(cpu_ms, 50)),
        "cpu_p95_ms": float(np.percentile(cpu_ms, 95)),
        "load_avg_1min": os.getloadavg()[0],
        "mean_tokens": float(np.mean([len(policy.tokenizer(o)["input_ids"]) for o in outputs])),
        "params_m": n_params / 1e6,
        "rss_mb": _rss_mb(),
        # after the timed decisions: safetensors weights are memory-mapped and count once they are touched
        "model_rss_mb": _rss_mb() - rss0,
    }


def measure_latency(spec: str, threads: int, n: int) -> dict:
    cmd = [sys.executable, __file__, "--latency-worker", spec, "--threads", str(threads), "--n", str(n)]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        return {"spec": spec, "error": proc.stderr[-2000:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------ report


def markdown(report: dict) -> str:
    lines = [f"# erra_coarse benchmark ({report['data']})", ""]
    for name, res in report.get("variants", {}).items():
        lines.append(f"## {name}: trained in {res['train_s']:.0f} s ({report['threads']} torch threads)")
        for mode in ("greedy", "constrained"):
            if mode not in res["eval"]:
                continue
            for table, rows in res["eval"][mode].items():
                lines += ["", f"{mode}, {table}:", "", "| group | accuracy | n |", "|---|---|---|"]
                lines += [f"| {k} | {v['accuracy']:.3f} | {v['n']} |" for k, v in rows.items()]
        lines.append("")
    if "no_touch_drop" in report:
        lines += [
            "## w/o touch: per-label accuracy drop vs ERRA (greedy)",
            "",
            "| label | ERRA | w/o touch |",
        ]
        lines += ["|---|---|---|"] + [
            f"| {k} | {a:.3f} | {b:.3f} |" for k, (a, b) in report["no_touch_drop"].items()
        ]
        lines.append("")
    lines += [
        "## Latency per decision (batch 1, CPU)",
        "",
        "Wall time, and the process's CPU time (what one idle core would take; the machine may be shared).",
        "",
        "| model | decoding | threads | params (M) | p50 ms | p95 ms | CPU p50 ms | CPU p95 ms | tokens |"
        " RSS MB | model MB | load avg |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report.get("latency", []):
        if "error" in r:
            lines.append(f"| {r['spec']} | error | | | | | | | | | | |")
            continue
        lines.append(
            f"| {r['spec']} | {r['decoding']} | {r['threads']} | {r['params_m']:.1f} | {r['p50_ms']:.1f} | "
            f"{r['p95_ms']:.1f} | {r['cpu_p50_ms']:.1f} | {r['cpu_p95_ms']:.1f} | {r['mean_tokens']:.1f} | "
            f"{r['rss_mb']:.0f} | {r['model_rss_mb']:.0f} | {r['load_avg_1min']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset-root", type=Path)
    parser.add_argument("--repo-id", default="lab/erra-coarse-pairs")
    parser.add_argument("--synthetic", type=int, default=0, help="episodes of synthetic data instead")
    parser.add_argument("--variants", default="erra,no_touch,infer_all")
    parser.add_argument("--epochs", type=float, default=10.0)
    parser.add_argument("--steps", type=int, default=0, help="training steps (instead of --epochs)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an ErraCoarseConfig field (repeatable)",
    )
    parser.add_argument(
        "--test-root", type=Path, help="test frames from this dataset (default: --dataset-root)"
    )
    parser.add_argument(
        "--erra-checkpoint", type=Path, help="evaluate this checkpoint as 'erra' (no training)"
    )
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--num-workers", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads for training and latency")
    parser.add_argument("--n", type=int, default=100, help="decisions timed per latency model")
    parser.add_argument("--latency-only", action="store_true")
    parser.add_argument("--latency-sizes", default="t5-small,t5-base")
    parser.add_argument("--out", type=Path, default=Path("outputs/bench_coarse"))
    parser.add_argument("--latency-worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.policy_overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set needs KEY=VALUE, got {item!r}")
        args.policy_overrides[key] = yaml.safe_load(value)
    if args.latency_worker:
        print(json.dumps(latency_worker(args.latency_worker, args.threads, args.n)))
        return

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    torch.set_num_threads(args.threads)
    import erra_hub.policies  # noqa: F401

    args.out.mkdir(parents=True, exist_ok=True)
    report: dict = {"threads": args.threads, "variants": {}, "latency": []}
    tiny_spec = "tiny-random"
    if not args.latency_only:
        if args.synthetic:
            from erra_hub.policies.erra_coarse.synthetic import write_dataset

            tmp = Path(tempfile.mkdtemp())
            root = tmp / "erra-coarse-synthetic"
            import atexit

            atexit.register(shutil.rmtree, tmp, ignore_errors=True)
            repo_id = "local/erra-coarse-synthetic"
            write_dataset(root, n_episodes=args.synthetic, seed=0, repo_id=repo_id)
            report["data"] = f"synthetic, {args.synthetic} episodes"
        else:
            if args.dataset_root is None:
                raise SystemExit("give --dataset-root (or --synthetic N, or --latency-only)")
            root, repo_id = args.dataset_root, args.repo_id
            report["data"] = f"{repo_id} at {root}"
        frames = test_frames(repo_id, args.test_root or root)
        report["test_data"] = str(args.test_root or root)
        report["settings"] = {"steps": args.steps or None, "epochs": args.epochs, **args.policy_overrides}
        for name in [v for v in args.variants.split(",") if v]:
            if name == "erra" and args.erra_checkpoint:
                ckpt, seconds = args.erra_checkpoint, float("nan")  # trained elsewhere (e.g. the quickstart)
            else:
                ckpt, seconds = train_variant(name, repo_id, root, args.out, args)
            report["variants"][name] = {
                "train_s": seconds,
                "checkpoint": str(ckpt),
                "eval": evaluate(name, ckpt, frames),
            }
            if name == "erra":
                tiny_spec = str(ckpt)
        if {"erra", "no_touch"} <= set(report["variants"]):
            a = report["variants"]["erra"]["eval"]["greedy"]["per_label"]
            b = report["variants"]["no_touch"]["eval"]["greedy"]["per_label"]
            report["no_touch_drop"] = {k: (a[k]["accuracy"], b[k]["accuracy"]) for k in a}
    else:
        report["data"] = "latency only"
    for spec in [tiny_spec, *[s for s in args.latency_sizes.split(",") if s]]:
        report["latency"].append(measure_latency(spec, args.threads, args.n))
    (args.out / "bench_coarse.json").write_text(json.dumps(report, indent=2))
    (args.out / "bench_coarse.md").write_text(markdown(report))
    print(markdown(report))


if __name__ == "__main__":
    main()
