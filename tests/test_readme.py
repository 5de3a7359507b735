"""The README's "Use it" blocks run as a user pastes them, on data laid out as `make quickstart` leaves it.

The blocks are read from README.md itself, so an edit that breaks one fails here. Two words change, each
only where a user's run differs from a test's: the planner trains 2 steps instead of 2,000, and the live
viewer (`--spawn`, which needs a display) writes an .rrd instead. The data is one oracle episode per task
of one task, written where the quickstart writes its own; `lab/erra-fine` is an untrained motor policy of
the default configuration pushed to a local hub.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
FENCE = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)
# the only edits a test makes to a pasted block: (what the README says, what the test runs)
EDITS = (("--steps=2000", "--steps=2"), ("--spawn", "--save live.rrd"))


def use_it_blocks(readme: Path = ROOT / "README.md") -> list[tuple[str, str]]:
    """(language, code) of each fenced block in the README's "## Use it" section, in order."""
    text = readme.read_text()
    section = text.split("\n## Use it\n", 1)[1].split("\n## ", 1)[0]
    return [(m.group(1), m.group(2)) for m in FENCE.finditer(section)]


def edited(code: str) -> str:
    for said, run in EDITS:
        code = code.replace(said, run)
    return code


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    """A folder as a user's clone is after `make quickstart`: the two datasets under outputs/quickstart/data
    and `lab/erra-fine` on the (local) hub."""
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    where = tmp_path_factory.mktemp("user")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HUB_CACHE": str(where / "hub"),
           "HF_LEROBOT_HOME": str(where / "lerobot"), "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}  # fmt: skip
    generate = [
        str(BIN / "erra-generate"), "--dataset=both", "--tasks=grasp_knife", "--episodes_per_task=1",
        "--split=train", "--workers=1", "--root=outputs/quickstart/data",
    ]  # fmt: skip
    subprocess.run(generate, cwd=where, env=env, check=True, capture_output=True)
    ErraFinePolicy(ErraFineConfig()).save_pretrained(where / "fine")
    push = [str(BIN / "erra-push"), "--policy-dir", "fine", "--repo-id", "lab/erra-fine"]
    done = subprocess.run(push, cwd=where, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return where, env


def test_the_readme_has_the_three_uses():
    blocks = use_it_blocks()
    assert [lang for lang, _ in blocks] == ["bash", "python", "bash"]
    assert (
        "lerobot-train" in blocks[0][1] and "from_pretrained" in blocks[1][1] and "erra-viz" in blocks[2][1]
    )
    for said, _ in EDITS:  # each edit still finds what it replaces: the README did not drift from the test
        assert any(said in code for _, code in blocks), said


@pytest.mark.parametrize("which", [0, 1, 2], ids=["lerobot-train", "from_pretrained", "erra-viz"])
def test_a_use_it_block_runs_as_pasted(user_dir, which):
    where, env = user_dir
    lang, code = use_it_blocks()[which]
    cmd = (
        [sys.executable, "-c", code] if lang == "python" else ["bash", "-euo", "pipefail", "-c", edited(code)]
    )
    done = subprocess.run(cmd, cwd=where, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{lang} block {which} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    if which == 0:
        assert list((where / "outputs" / "my_planner").rglob("model.safetensors"))
    if which == 2:
        assert (where / "live.rrd").stat().st_size > 0 and (where / "ep0.rrd").stat().st_size > 0


# -- every number in the README's prose comes from somewhere -------------------------------------------------
# Numbers inside a rendered results block come from its result file (tests/test_docs_results.py checks them);
# code blocks are run above. Every other number is a name (below) or a claim traced to what it states.
NAMES = (
    r"RA-L 2023", r"MiniLM-L6-v2", r"\bT5\b", r"T5-base", r"Tab\. [23]", r"\b3D\b", r"95% intervals", r"HF_HUB_OFFLINE=1",
)  # fmt: skip


def _yaml(name: str) -> dict:
    import yaml

    return yaml.safe_load((ROOT / "recipes" / name).read_text())


def _claims() -> list[tuple[str, tuple]]:
    """(pattern, the values its groups must equal, derived from the code, recipes and result files)."""
    from erra_hub.scripts.erra_run import GATE_MISSED
    from erra_hub.sim.scenes import SCENES
    from erra_hub.tasks import TASK_IDS
    from erra_hub.viz.viewer_check import SEED, TASK

    quick, paper = _yaml("quickstart.yaml"), _yaml("paper_cpu.yaml")
    published = json.loads((ROOT / "docs" / "results" / "quickstart.json").read_text())
    gate = published["targets"]["plan_success"]
    margin_points = round(100 * (published["measured"]["plan_success"] - gate))
    erra = paper["members"]["erra"]["evaluate"]
    unseen = [e for e in erra["extra"] if e["name"].startswith("unseen")]
    others = {e["trials-per-task"] for e in erra["extra"] if not e["name"].startswith("unseen")}
    others |= {paper["members"][m]["evaluate"]["trials_per_task"] for m in ("no_touch", "infer_all")}
    assert len(others) == 1 and {e["trials-per-task"] for e in unseen} == {erra["trials_per_task"]}
    words = {1: "one", 2: "two", 3: "three"}
    cores = {quick["generate"]["workers"], quick["evaluate"]["workers"], paper["parallel_jobs"]}
    assert len(cores) == 1
    return [
        (r"(\d+) scenes and (\d+) tasks", (len(SCENES), len(TASK_IDS))),
        (r"Python (\d+\.\d+)", (".".join((ROOT / ".python-version").read_text().strip().split(".")[:2]),)),
        (r"on (\d+) CPU cores", (*cores,)),
        (r"quiet\s(\d+)-core machine", (*cores,)),
        (r"then about (\d+) minutes", (round(published["wall_time"]["seconds"] / 60),)),  # /usr/bin/time
        (r"\((\d+) oracle episodes per task", (quick["generate"]["episodes_per_task"],)),
        (r"test seeds \((\d+) trials per task", (quick["evaluate"]["trials_per_task"],)),
        (r"seen split, (\d+) trials per task\)", (quick["evaluate"]["trials_per_task"],)),
        (r"exits (\d+) when one is\smissed", (GATE_MISSED,)),
        (r"and exits (\d+)\.", (0,)),
        (r"about (\w+) point", (words[margin_points],)),
        (r"One (\d+)-episode-per-task generation", (paper["generate"]["episodes_per_task"],)),
        (
            r"ERRA seen and the (\w+) unseen splits (\d+) trials per task, every other row (\d+);",
            (words[len(unseen)], erra["trials_per_task"], *others),
        ),
        (r"budget is (\w+)\shours", (words[paper["budget_s"] // 3600],)),
        (r"\((\w+), seed (\d+)\) in Rerun's web viewer", (TASK, SEED)),
    ]


def readme_prose(text: str) -> str:
    """The README without its rendered results blocks, its code blocks and its inline code."""
    text = re.sub(r"<!-- results:(\w+):start -->.*?<!-- results:\1:end -->", "", text, flags=re.S)
    # a code block's comments are prose ("# about 13 minutes"); its code runs in the tests above
    text = FENCE.sub(lambda m: "\n".join(re.findall(r"#\s(.*)$", m.group(2), flags=re.M)), text)
    return re.sub(r"`[^`\n]*`", "", text)


def untraced_numbers(text: str, claims: list[tuple[str, tuple]]) -> list[str]:
    """Each number of the prose that no name and no claim covers, and each claim whose value is not what its
    source says (or that the README no longer makes)."""
    prose, covered, problems = readme_prose(text), set(), []
    for pattern in NAMES:
        for m in re.finditer(pattern, prose):
            covered |= set(range(m.start(), m.end()))
    for pattern, values in claims:
        found = list(re.finditer(pattern, prose))
        if not found:
            problems.append(f"no longer in the README: {pattern!r}")
        for m in found:
            covered |= set(range(m.start(), m.end()))
            if m.groups() != tuple(str(v) for v in values):
                problems.append(f"{m.group(0)!r} says {m.groups()}, its source says {values}")
    for m in re.finditer(r"\d+(?:\.\d+)?", prose):
        if not set(range(m.start(), m.end())) <= covered:
            line = prose[: m.start()].count("\n") + 1
            problems.append(f"untraced number {m.group(0)!r} in {prose.splitlines()[line - 1].strip()!r}")
    return problems


def test_every_number_in_the_readme_is_rendered_or_traced_to_its_source():
    assert untraced_numbers((ROOT / "README.md").read_text(), _claims()) == []


def test_the_number_check_catches_a_typed_number_and_a_stale_claim():
    text = (ROOT / "README.md").read_text()
    claims = _claims()
    typed = text.replace("## Use it\n", "## Use it\n\nIt plans 97% of the seen tasks.\n")
    assert any("untraced number '97'" in p for p in untraced_numbers(typed, claims))
    stale = text.replace("(30 oracle episodes per task", "(50 oracle episodes per task")
    assert any("says ('50',)" in p for p in untraced_numbers(stale, claims))
