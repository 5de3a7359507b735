"""Model cards rendered from the templates in ``model_cards/`` with real numbers (never typed by hand)."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from string import Template

CARD_TEMPLATES = {"erra_coarse": "erra-coarse.md", "erra_fine": "erra-fine.md"}


def _template_text(name: str) -> str:
    repo_copy = Path(__file__).resolve().parents[2] / "model_cards" / name
    if repo_copy.exists():
        return repo_copy.read_text()
    return resources.files("erra_hub.hub").joinpath(name).read_text()  # pragma: no cover - wheel installs


def results_table(report: dict | None) -> str:
    if not report:
        return "No evaluation report was given when this card was rendered."
    lines = [
        f"`erra-eval` on test seeds: agent `{report.get('agent')}`, split `{report.get('split')}`, perturbation "
        f"`{report.get('perturbation')}`, {report.get('trials_per_task')} trials per task, fine side "
        f"`{report.get('fine')}`.",
        "",
        "| family | plan success | 95% CI | task success | 95% CI |",
        "|---|---|---|---|---|",
    ]
    for fam, r in report["families"].items():
        pc, tc = r["plan_ci95"], r["task_ci95"]
        lines.append(
            f"| {fam} | {100 * r['plan_success']:.1f}% | [{100 * pc[0]:.1f}, {100 * pc[1]:.1f}] | "
            f"{100 * r['task_success']:.1f}% | [{100 * tc[0]:.1f}, {100 * tc[1]:.1f}] |"
        )
    return "\n".join(lines)


def count_parameters(policy_dir: Path) -> tuple[int, int]:
    """(trainable, total) parameters of a saved policy, by loading it."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    import erra_hub.policies  # noqa: F401

    cfg = PreTrainedConfig.from_pretrained(str(policy_dir))
    cfg.device = "cpu"
    policy = get_policy_class(cfg.type).from_pretrained(str(policy_dir), config=cfg)
    total = sum(p.numel() for p in policy.parameters())
    trainable = (
        sum(p.numel() for p in policy.get_optim_params()) if hasattr(policy, "get_optim_params") else total
    )
    return trainable, total


def render_model_card(
    policy_dir: str | Path, repo_id: str, dataset: str, command: str, report: dict | None = None
) -> str:
    policy_dir = Path(policy_dir)
    config = json.loads((policy_dir / "config.json").read_text())
    kind = config.get("type")
    if kind not in CARD_TEMPLATES:
        raise ValueError(f"no card template for policy type {kind!r}; known: {sorted(CARD_TEMPLATES)}")
    trainable, total = count_parameters(policy_dir)
    values = {
        "repo_id": repo_id,
        "dataset": dataset,
        "command": command,
        "config": json.dumps(config, indent=2),
        "results": results_table(report),
        "trainable": f"{trainable:,}",
        "total": f"{total:,}",
        "plan_mode": config.get("plan_mode", ""),
        "use_tactile": str(config.get("use_tactile", True)).lower(),
        "backbone": config.get("backbone", ""),
        "image_encoder": config.get("image_encoder", ""),
    }
    return Template(_template_text(CARD_TEMPLATES[kind])).substitute(values)
