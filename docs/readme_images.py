"""Regenerates the README's pictures under ``docs/images/`` (``make readme-images``).

    python docs/readme_images.py [--viewer-shot outputs/viewer_check/viewer.png]
                                 [--per-task outputs/quickstart/eval/per_task.png]

- ``viewer.png``: the viewer check's screenshot (``make viewer-check``), scaled down.
- ``depth_heightmap.png``: one depth frame of a scene and the heightmap both policies can read
  (``erra_hub.policies.heightmap.HeightmapProjector``), rendered here.
- ``per_task.png``: the quickstart's per-task chart, copied when ``make quickstart`` has written it.

Every picture is kept under ``MAX_BYTES`` (a palette PNG, scaled down until it fits).
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "images"
MAX_BYTES = 200_000
SCENE_TASK, SCENE_SEED = "put_into_drawer_clean_table", 3  # drawer, a drawer item and trash: a busy table


def save_small(img, path: Path, width: int, max_bytes: int = MAX_BYTES) -> int:
    """Saves a PIL image as a PNG of at most ``width`` px: true colour if it fits ``max_bytes``, else a
    256-colour palette, scaled down until it fits."""
    from PIL import Image

    img = img.convert("RGB")
    while True:
        w = min(width, img.width)
        small = img.resize((w, round(img.height * w / img.width)), Image.LANCZOS) if w < img.width else img
        for candidate in (small, small.quantize(colors=256, method=Image.Quantize.FASTOCTREE)):
            buf = io.BytesIO()
            candidate.save(buf, format="PNG", optimize=True)
            if buf.tell() <= max_bytes:
                path.write_bytes(buf.getvalue())
                return buf.tell()
        if width < 200:
            raise ValueError(f"{path.name} does not fit in {max_bytes} bytes even at {w} px wide")
        width = int(width * 0.85)


def depth_and_heightmap(path: Path) -> int:
    """One depth frame of ``SCENE_TASK`` and its heightmap, side by side (matplotlib)."""
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch
    from PIL import Image

    import erra_hub.envs  # noqa: F401  (registers the envs)
    from erra_hub.policies.heightmap import HEIGHTMAP_UNIT_M, HeightmapProjector

    env = gym.make("erra_hub/ErraTask-v0", task=SCENE_TASK)
    try:
        obs, _ = env.reset(seed=SCENE_SEED)
        instruction = env.unwrapped.task_description
    finally:
        env.close()
    depth_m = np.asarray(obs["depth"], np.float32)  # (240, 320) metres
    with torch.no_grad():
        height = HeightmapProjector()(torch.from_numpy(depth_m)[None, None])[0, 0].numpy() * HEIGHTMAP_UNIT_M
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8), dpi=100, gridspec_kw={"width_ratios": [4, 3]})
    im = a.imshow(depth_m, cmap="viridis")
    a.set_title("depth (m), 240 x 320", fontsize=10)
    fig.colorbar(im, ax=a, fraction=0.035)
    im = b.imshow(height * 100.0, cmap="magma", origin="lower")
    b.set_title("heightmap (cm above the table, 1 cm cells)", fontsize=10)
    b.set_xlabel("y cell")
    b.set_ylabel("x cell")
    fig.colorbar(im, ax=b, fraction=0.045)
    a.axis("off")
    fig.suptitle(f"{SCENE_TASK}, seed {SCENE_SEED}: “{instruction}”", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return save_small(Image.open(buf), path, width=900)


def main(argv: list[str] | None = None) -> int:
    from PIL import Image

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--viewer-shot", type=Path, default=Path("outputs/viewer_check/viewer.png"))
    ap.add_argument("--per-task", type=Path, default=Path("outputs/quickstart/eval/per_task.png"))
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    missing = []
    n = depth_and_heightmap(OUT / "depth_heightmap.png")
    print(f"wrote {OUT / 'depth_heightmap.png'} ({n / 1000:.0f} KB)")
    for src, name, width, how in (
        (args.viewer_shot, "viewer.png", 1100, "make viewer-check"),
        (args.per_task, "per_task.png", 900, "make quickstart"),
    ):
        if src.is_file():
            n = save_small(Image.open(src), OUT / name, width=width)
            print(f"wrote {OUT / name} ({n / 1000:.0f} KB) from {src}")
        else:
            missing.append(f"{src} (run `{how}` first); kept the committed {OUT / name}")
    for m in missing:
        print(f"not found: {m}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
