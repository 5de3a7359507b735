"""``bench_fine.py`` with ensembles: ``--policy NAME=CKPT_A+CKPT_B+...`` decides with the members' per-head
log-probabilities averaged (a product of experts: the joint x/y map, z, yaw and close each), every other
argument as in ``bench_fine.py``. An analysis of training-seed variance (docs/motor.md), not a shipped policy:
the ensemble exists only inside this benchmark.

    python benchmarks/bench_fine_ensemble.py --policy ens3=A+B+C --policy a=A --episodes-per-skill 50 --skip-throughput
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_fine  # noqa: E402

from erra_hub.policies.erra_fine.output import ErraFineOutput  # noqa: E402

_load_one = bench_fine.load_policy


def load_policy(path: str | None):
    """One checkpoint as ``bench_fine`` loads it, or ``A+B+...``: the first member, deciding for all."""
    if not path or "+" not in path:
        return _load_one(path)
    members = [_load_one(p) for p in path.split("+")]
    nvec = list(members[0].config.action_nvec)
    if any(list(m.config.action_nvec) != nvec or m.config.vocab != members[0].config.vocab for m in members):
        raise ValueError(f"ensemble members must share action_nvec and vocab: {path}")
    forwards = [m.model.forward for m in members]  # bound before the first member's is replaced

    def forward(depth, ids, tactile):  # the inference call; no BC augmentation here
        outs = [f(depth, ids, tactile) for f in forwards]
        heads = [
            torch.cat([torch.log_softmax(s, 1) for s in torch.split(o.logits, nvec, 1)], 1) for o in outs
        ]
        xy = [torch.log_softmax(o.xy_logits, 1) for o in outs] if outs[0].xy_logits is not None else None
        return ErraFineOutput(
            torch.stack(heads).mean(0),
            torch.stack([o.value for o in outs]).mean(0),
            None if xy is None else torch.stack(xy).mean(0),
        )

    members[0].model.forward = forward
    return members[0]


if __name__ == "__main__":
    bench_fine.load_policy = load_policy
    sys.exit(bench_fine.main())
