"""Reading .rrd recordings back with Rerun's own reader (``rerun.experimental.RrdReader``)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class LoggedEpisode:
    path: Path
    depths: list = field(default_factory=list)  # distinct observations, in order
    steps: list[str] = field(default_factory=list)
    actions: list = field(default_factory=list)
    step_ends: int = 0
    cuts: int = 0  # objects cut (each an event)
    result: object = None
    counts: dict = field(default_factory=dict)


def read_rows(path: Path) -> dict[str, list[dict]]:
    """entity path (without the leading "/") -> its temporal rows, ordered by log_tick; static rows
    under the key "static:<entity>". Each row is a dict of column name -> value."""
    from rerun.experimental import RrdReader

    rows: dict[str, list[dict]] = defaultdict(list)
    for chunk in RrdReader(path).store().stream():
        key = chunk.entity_path.lstrip("/")
        rows[f"static:{key}" if chunk.is_static else key].extend(chunk.to_record_batch().to_pylist())
    for key, rs in rows.items():
        if not key.startswith("static:"):
            rs.sort(key=lambda r: r["log_tick"])
    return dict(rows)


def column(rows: list[dict], suffix: str) -> list:
    """The values of the one column whose name ends with ``suffix`` (e.g. "TextLog:text")."""
    names = {n for r in rows for n in r if n.endswith(suffix)}
    assert len(names) == 1, f"columns ending in {suffix!r}: {sorted(names)}"
    name = names.pop()
    return [r[name] for r in rows if r.get(name) is not None]
