"""The paper's tables from erra-eval reports (``erra_hub.eval.paper``): rows placed by what they measured."""

import pytest

from erra_hub.eval.paper import build_paper_report, render_paper_markdown, row_kind
from erra_hub.eval.report import build_report


def _report(plan_ok: int, n: int = 4, **meta) -> dict:
    rows = [
        {
            "task_id": "open_drawer",
            "seed": i,
            "plan_success": i < plan_ok,
            "task_success": i < plan_ok,
            "decisions": 2,
            "wall_s": 1.0,
            "events": [],
        }
        for i in range(n)
    ]
    base = {"agent": "erra", "split": "seen", "perturbation": "none", "trials_per_task": n, "variant": "full"}
    return build_report(rows, {**base, **meta})


def test_rows_are_placed_by_what_they_measured():
    assert row_kind(_report(4)) == ("tab2", "erra")
    assert row_kind(_report(4, variant="no_touch")) == ("tab2", "erra_no_touch")
    assert row_kind(_report(4, agent="infer_all")) == ("tab2", "infer_all")
    assert row_kind(_report(4, split="unseen_noun")) == ("tab3", "unseen_noun")
    assert row_kind(_report(4, perturbation="human_add")) == ("perturbation", "human_add")
    assert row_kind(_report(4, split="unseen_noun", agent="infer_all"))[0] == "other"
    assert row_kind(_report(4, split="unseen_verb", instructions_file="docs/x.json")) == (
        "other",
        "erra, instructions x.json",
    )


def test_two_reports_for_one_row_are_refused():
    with pytest.raises(ValueError, match="'a' and 'b' both measure"):
        build_paper_report({"a": _report(4), "b": _report(3)})


def test_ordering_claims_say_whether_the_intervals_separate():
    rep = build_paper_report(
        {
            "erra": _report(40, n=40),
            "nt": _report(10, n=40, variant="no_touch"),
            "ia": _report(38, n=40, agent="infer_all"),
        }
    )
    claims = {c["claim"]: c["measured"] for c in rep["claims"]}
    assert claims["ERRA > erra_no_touch (plan_success)"] == "yes, intervals apart"
    assert claims["ERRA > infer_all (plan_success)"] == "yes, intervals overlap"
    md = render_paper_markdown(rep)
    assert "| Unseen verb (ours) | - | not run" in md and "| Unseen verb (paper) | 500 | 99% | 94%" in md
