"""``erra-push``: publish a policy or a dataset to the local hub (default) or the Hugging Face Hub.

erra-push --policy-dir OUT/checkpoints/last/pretrained_model --repo-id lab/erra-fine [--report eval/report.json]
erra-push --dataset-dir outputs/data/erra-coarse-pairs --repo-id lab/erra-coarse-pairs
erra-push --env --repo-id lab/erra-sim   # the simulator as a LeRobot EnvHub repo (env.py with make_env)
erra-push --clear lab/erra-fine --repo-type model
... --to-hub [--public]   # the real upload, private by default (needs a token and network)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from erra_hub.hub.push import check_repo_id, clear_local, push_local, push_to_hub


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="erra-push", description=__doc__.split("\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--policy-dir", type=Path)
    src.add_argument("--dataset-dir", type=Path)
    src.add_argument("--env", action="store_true", help="publish the simulator as a LeRobot EnvHub repo")
    src.add_argument("--clear", metavar="REPO_ID", help="remove a repo from the local hub")
    ap.add_argument("--repo-id")
    ap.add_argument("--repo-type", choices=("model", "dataset"), default="model", help="with --clear")
    ap.add_argument("--report", type=Path, help="evaluation report.json whose numbers go into the model card")
    ap.add_argument("--dataset-id", default=None, help="training dataset named in the model card")
    ap.add_argument("--command", default=None, help="training command shown in the model card")
    ap.add_argument("--to-hub", action="store_true", help="also upload to the Hugging Face Hub")
    ap.add_argument("--public", action="store_true", help="with --to-hub: a public repo (default private)")
    return ap


def push(
    policy_dir=None,
    dataset_dir=None,
    repo_id=None,
    report=None,
    dataset_id=None,
    command=None,
    to_hub=False,
    public=False,
) -> dict:
    """Library entry point of the CLI (used by ``erra-run``)."""
    if repo_id is None:
        raise ValueError("--repo-id is required")
    check_repo_id(repo_id)  # before anything is rendered, written or uploaded
    card = None
    if policy_dir is not None:
        from erra_hub.hub.cards import render_model_card

        rep = json.loads(Path(report).read_text()) if report else None
        cfg = (
            json.loads((Path(policy_dir) / "config.json").read_text())
            if (Path(policy_dir) / "config.json").exists()
            else {}
        )
        default_ds = "lab/erra-rollouts" if cfg.get("type") == "erra_fine" else "lab/erra-coarse-pairs"
        card = render_model_card(
            policy_dir, repo_id, dataset_id or default_ds, command or "(not recorded)", rep
        )
        folder, kind = Path(policy_dir), "model"
    else:
        folder, kind = Path(dataset_dir), "dataset"
    res = push_local(folder, repo_id, kind, card)
    out = {"repo_id": repo_id, "repo_type": kind, "revision": res.revision, "snapshot": str(res.snapshot)}
    if res.lerobot_home is not None:
        out["lerobot_home"] = str(res.lerobot_home)
    if to_hub:
        out["url"] = push_to_hub(folder, repo_id, kind, private=not public, card=card)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        if a.clear:
            removed = clear_local(a.clear, a.repo_type)
            print("removed:", *map(str, removed)) if removed else print(f"{a.clear} is not in the local hub")
            return 0
        if a.env:
            from erra_hub.hub.envhub import push_env

            if a.repo_id is None:
                raise ValueError("--repo-id is required")
            res = push_env(a.repo_id, to_hub=a.to_hub, private=not a.public)
            out = {"repo_id": res.repo_id, "revision": res.revision, "snapshot": str(res.snapshot)}
            out |= {"url": res.url} if res.url else {}
            print(json.dumps(out, indent=2))
            return 0
        out = push(
            a.policy_dir, a.dataset_dir, a.repo_id, a.report, a.dataset_id, a.command, a.to_hub, a.public
        )
    except ValueError as e:
        ap.error(str(e))
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
