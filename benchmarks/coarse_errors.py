"""Where a trained planner's next-step decisions go wrong: its confusions on test pairs, and what it saw.

    HF_HUB_OFFLINE=1 python benchmarks/coarse_errors.py --checkpoint CKPT --test-root TEST_ROOT --out OUT

``TEST_ROOT`` is a coarse-pairs dataset of test seeds, e.g.
``erra-generate --dataset coarse --episodes-per-task 10 --tasks all --split test --root TEST_ROOT``.
For every pair it runs ``generate_text_batch`` (greedy, as ``bench_coarse.py``) and writes

* ``coarse_errors.json``: every wrong decision (task, episode, step index, tactile bit, label, prediction);
* ``coarse_errors.md``: the confusions (label -> prediction, with the tactile bit) counted, per task;
* ``coarse_errors.png``: for the first ``--figures`` erring episodes, the heightmap of every decision of
  the episode (what ``depth_input=height`` planners see, before their crop), titled with the label, and
  the wrong prediction named.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from bench_coarse import predict, test_frames  # noqa: E402  (the same test frames and decoding)

from erra_hub.commands import this_machine  # noqa: E402
from erra_hub.core.constants import DEPTH_KEY, NEXT_STEP_KEY, STATE_KEY, TASK_ID_KEY  # noqa: E402


def tactile(frame) -> int:
    return int(frame[STATE_KEY].reshape(-1)[0])


def errors(frames, predicted) -> list[dict]:
    return [
        {
            "task": str(f[TASK_ID_KEY]),
            "episode": int(f["episode_index"]),
            "k": int(f["frame_index"]),
            "tactile": tactile(f),
            "instruction": f["task"],
            "label": f[NEXT_STEP_KEY],
            "predicted": p,
        }
        for f, p in zip(frames, predicted, strict=True)
        if p != f[NEXT_STEP_KEY]
    ]


def markdown(rows: list[dict], frames, command: str) -> str:
    per_task = Counter(str(f[TASK_ID_KEY]) for f in frames)
    wrong = Counter(r["task"] for r in rows)
    conf = Counter((r["label"], r["predicted"], r["tactile"]) for r in rows)
    lines = [
        "# Where the planner's next-step decisions go wrong",
        "",
        f"Command: `{command}`  ",
        f"Machine: {this_machine()}. Greedy decoding, test seeds: {len(rows)} wrong of {len(frames)} decisions.",
        "",
        "| label | predicted | tactile | n |",
        "|---|---|---|---|",
        *[f"| {label} | {pred} | {t} | {n} |" for (label, pred, t), n in conf.most_common()],
        "",
        "| task | wrong | decisions |",
        "|---|---|---|",
        *[f"| {t} | {wrong.get(t, 0)} | {n} |" for t, n in sorted(per_task.items())],
    ]
    return "\n".join(lines) + "\n"


def figure(rows: list[dict], frames, path: Path, n: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from erra_hub.policies.heightmap import HeightmapProjector

    project = HeightmapProjector()
    by_episode = defaultdict(list)
    for f in frames:
        by_episode[int(f["episode_index"])].append(f)
    shown = list(dict.fromkeys(r["episode"] for r in rows))[:n]
    if not shown:
        return
    width = max(len(by_episode[e]) for e in shown)
    fig, axes = plt.subplots(len(shown), width, figsize=(2.6 * width, 2.4 * len(shown)), squeeze=False)
    for row, ep in zip(axes, shown, strict=True):
        wrong = {r["k"]: r["predicted"] for r in rows if r["episode"] == ep}
        for ax in row:
            ax.axis("off")
        for ax, f in zip(row, by_episode[ep], strict=False):
            heights = project(f[DEPTH_KEY][None].float() / 1000.0)[0, 0].numpy()  # mm -> m
            ax.imshow(heights, vmin=0.0, vmax=1.0)  # 0 .. 10 cm above the table
            k = int(f["frame_index"])
            title = f"k={k} touch={tactile(f)}\n{f[NEXT_STEP_KEY]}"
            if k in wrong:
                title += f"\npredicted: {wrong[k]}"
            ax.set_title(title, fontsize=7, color="red" if k in wrong else "black")
        row[0].text(-0.1, 0.5, f"{by_episode[ep][0]['task']}", transform=row[0].transAxes, fontsize=7,
                    rotation=90, va="center", ha="right")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a trained erra_coarse pretrained_model folder")
    ap.add_argument("--test-root", type=Path, required=True, help="a coarse-pairs dataset of test seeds")
    ap.add_argument("--repo-id", default="lab/erra-coarse-pairs")
    ap.add_argument("--figures", type=int, default=6, help="erring episodes drawn in coarse_errors.png")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    import torch

    from erra_hub.policies.loading import load_coarse_with_preprocessor

    torch.set_num_threads(1)
    frames = test_frames(a.repo_id, a.test_root)
    policy, pre, _ = load_coarse_with_preprocessor(a.checkpoint)
    policy.eval()
    rows = errors(frames, predict(policy, frames, False, pre=pre))
    command = "python benchmarks/coarse_errors.py " + " ".join(sys.argv[1:])
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "coarse_errors.json").write_text(
        json.dumps(
            {"command": command, "checkpoint": a.checkpoint, "decisions": len(frames), "errors": rows},
            indent=1,
        )
    )
    (a.out / "coarse_errors.md").write_text(markdown(rows, frames, command))
    figure(rows, frames, a.out / "coarse_errors.png", a.figures)
    print((a.out / "coarse_errors.md").read_text())


if __name__ == "__main__":
    main()
