"""How well motor policies fit the frames they were trained on: per action-language template and primitive.

    python benchmarks/bc_fit.py --dataset-root outputs/quickstart/data/erra-rollouts \
        --policy bc_2k=outputs/fine_bc/checkpoints/002000/pretrained_model \
        --policy bc_6k=outputs/fine_bc/checkpoints/006000/pretrained_model --out outputs/bc_fit

Every frame of a rollouts dataset (``<ns>/erra-rollouts``, the oracle's labels) is decided by each policy
(deterministic, ``select_action``), and the decision is compared with the frame's label: the share whose x/y
cell is within one bin of the label's, and the share equal to it in all five bins. Set beside
``bench_fine.py``'s test-seed success, it tells a policy that has not yet fitted its data (training fit as low
as the test success) from one that has and does not generalise (training fit near 1, test success lower).

Writes ``<out>/bc_fit.json`` and ``<out>/bc_fit.md``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections import defaultdict
from pathlib import Path

import torch

from erra_hub.core.constants import ACTION_LANGUAGE_KEY, DEPTH_KEY, PRIMITIVE_INDEX_KEY
from erra_hub.core.language import TEMPLATES, parse_step

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fine import load_policy  # noqa: E402

BATCH = 64


def fit(policy, ds) -> dict[str, dict]:
    """``{"<skill>/k<primitive>": {"n", "xy_within_1_bin", "exact"}}`` over every frame of ``ds``."""
    scale = 1e-3 if policy.config.depth_unit == "mm" else 1.0  # the dataset stores millimetres
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
    for b in torch.utils.data.DataLoader(ds, batch_size=BATCH):  # in order; strings batch as lists
        b[DEPTH_KEY] = b[DEPTH_KEY].float() * scale
        with torch.no_grad():
            decided = policy.select_action(b).long()
        label = b["action"].long()
        near = (decided[:, :2] - label[:, :2]).abs().amax(1) <= 1
        exact = (decided == label).all(1)
        for j, text in enumerate(b[ACTION_LANGUAGE_KEY]):
            c = counts[f"{parse_step(text).skill.value}/k{int(b[PRIMITIVE_INDEX_KEY][j])}"]
            c[0] += 1
            c[1] += int(near[j])
            c[2] += int(exact[j])
    return {
        key: {"n": n, "xy_within_1_bin": near / n, "exact": exact / n}
        for key, (n, near, exact) in sorted(counts.items())
    }


def markdown(result: dict) -> str:
    names = list(result["policies"])
    keys = sorted({k for r in result["policies"].values() for k in r})
    lines = [
        "# erra_fine on its own training frames",
        "",
        f"Command: `{result['command']}`",
        "",
        f"Dataset: `{result['dataset_root']}` ({result['frames']} frames). Per action-language template and "
        "primitive k: the share of frames whose decided x/y cell is within one bin of the oracle's label, and "
        "(in brackets) the share equal to the label in all five bins.",
        "",
        "| skill | template | k | n | " + " | ".join(names) + " |",
        "|---|---|---|---|" + "---|" * len(names),
    ]
    templates = {s.value: t for s, t in TEMPLATES.items()}
    for key in keys:
        skill, k = key.split("/k")
        n = next(r[key]["n"] for r in result["policies"].values() if key in r)
        cells = [
            f"{r[key]['xy_within_1_bin']:.3f} ({r[key]['exact']:.3f})" if key in r else "-"
            for r in result["policies"].values()
        ]
        lines.append(f"| {skill} | {templates.get(skill, '')} | {k} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset-root", required=True, help="a rollouts dataset folder (<ns>/erra-rollouts)")
    ap.add_argument("--repo-id", default="lab/erra-rollouts")
    ap.add_argument("--policy", action="append", required=True, metavar="NAME=CHECKPOINT")
    ap.add_argument("--out", default="outputs/bc_fit")
    args = ap.parse_args(argv)
    policies = {}
    for spec in args.policy:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            ap.error(f"--policy takes NAME=CHECKPOINT, got {spec!r}")
        if not Path(path).is_dir():
            ap.error(f"--policy {name}: no checkpoint folder {path!r}")
        policies[name] = load_policy(path)
    root = Path(args.dataset_root)
    if not (root / "meta" / "info.json").is_file():
        ap.error(f"--dataset-root {root} is not a LeRobot dataset (no meta/info.json)")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(args.repo_id, root=root)
    missing = {"action", PRIMITIVE_INDEX_KEY, ACTION_LANGUAGE_KEY, DEPTH_KEY} - set(ds.features)
    if missing:
        ap.error(f"--dataset-root {root} is not a rollouts dataset: no {sorted(missing)}")
    result = {
        "command": "python benchmarks/bc_fit.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "dataset_root": str(root),
        "frames": len(ds),
        "policies": {},
    }
    for name, policy in policies.items():
        print(f"[bc_fit] {name}: {len(ds)} frames", flush=True)
        result["policies"][name] = fit(policy, ds)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bc_fit.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "bc_fit.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
