"""What users read names no machine paths, no work sessions and no missing design document.

README.md, docs/ (result files included), model_cards/, dataset_cards/, recipes/, benchmarks/ and scripts/ are
read by people who have neither the machine the results came from nor its scratch folders: a command that
reproduces a result uses paths relative to the repository (or ``$OUT``), and the design is ``docs/design.md``.
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# What users read, relative to the repository: files, or folders searched recursively.
USER_FACING = ("README.md", "docs", "model_cards", "dataset_cards", "recipes", "benchmarks", "scripts")
FORBIDDEN = {
    "a machine path (/tmp/)": re.compile(r"/tmp/"),
    "a machine path (/root/)": re.compile(r"/root/"),
    "a machine path (/work/)": re.compile(r"/work/"),
    "a work session": re.compile(r"[Ss]ession [0-9]"),
    "a work item": re.compile(r"\b[Tt]he issue\b"),
    "a numbered work item": re.compile(r"\b[Ii]ssue[- ]?#?[0-9]+"),
    "a design document that is not in the repository": re.compile(r"DESIGN section"),
}


def text_files(root: Path) -> list[Path]:
    """The user-facing files under ``root`` that are text (binary files such as PNGs are skipped)."""
    out = []
    for name in USER_FACING:
        path = root / name
        candidates = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
        for p in candidates:
            try:
                p.read_text(encoding="utf-8")
            except UnicodeDecodeError:
                continue
            out.append(p)
    return out


def offending_lines(root: Path) -> list[str]:
    """``path:line: what: text`` for every line of a user-facing text file that matches a forbidden pattern."""
    problems = []
    for path in text_files(root):
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for what, pattern in FORBIDDEN.items():
                if pattern.search(line):
                    shown = line.strip()
                    shown = shown if len(shown) <= 160 else shown[:157] + "..."
                    problems.append(f"{path.relative_to(root)}:{number}: {what}: {shown}")
    return problems


def test_user_facing_files_name_no_machine_paths_or_sessions():
    assert (ROOT / "README.md").is_file() and (ROOT / "docs" / "design.md").is_file()
    problems = offending_lines(ROOT)
    assert not problems, "\n".join(problems)


def test_the_check_finds_each_pattern_and_skips_binary_files(tmp_path):
    (tmp_path / "README.md").write_text("# ok\nsee docs/design.md\n")
    (tmp_path / "docs" / "results" / "bench").mkdir(parents=True)
    bad = [
        "source: /tmp/qs40/outputs/quickstart/eval/report.json",
        '"python": "/root/.cache/x"',
        "git clone /work/main x",
        "the final code of Session 23",
        "the issue's targets",
        "DESIGN section 5",
    ]
    (tmp_path / "docs" / "results" / "bench" / "x.md").write_text("fine\n" + "\n".join(bad) + "\n")
    (tmp_path / "docs" / "images").mkdir()
    (tmp_path / "docs" / "images" / "x.png").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe/tmp/")
    (tmp_path / "recipes").mkdir()
    (tmp_path / "recipes" / "r.yaml").write_text("steps: 2000  # outputs/quickstart, $OUT/base\n")
    problems = offending_lines(tmp_path)
    assert [p.split(":")[1] for p in problems] == ["2", "3", "4", "5", "6", "7"]
    assert all(p.startswith("docs/results/bench/x.md:") for p in problems)
