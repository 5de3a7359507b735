"""Read a saved recording back with Rerun's own reader: its entity tree, entries and sizes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from erra_hub.viz._rerun import require_rerun


@dataclass
class EntityNode:
    """One entity of a recording: entries on the timelines, whether it has static data, its size."""

    path: str
    entries: int = 0  # temporal rows
    static: bool = False
    kib: float = 0.0  # in-memory Arrow size of its chunks
    timelines: tuple[str, ...] = ()


def entity_tree(path: str | Path) -> dict[str, EntityNode]:
    """Entity path -> ``EntityNode`` for the first recording of an ``.rrd``, sorted by path.

    Raises:
        FileNotFoundError: no such file.
    """
    require_rerun()
    from rerun.experimental import RrdReader

    if not Path(path).is_file():
        raise FileNotFoundError(f"no recording at {path}")
    tree: dict[str, EntityNode] = {}
    for chunk in RrdReader(path).store().stream():
        node = tree.setdefault(chunk.entity_path, EntityNode(chunk.entity_path))
        node.static |= chunk.is_static
        if not chunk.is_static:
            node.entries += chunk.num_rows
            node.timelines = tuple(sorted(set(node.timelines) | set(chunk.timeline_names)))
        node.kib += chunk.to_record_batch().nbytes / 1024
    return dict(sorted(tree.items()))


def format_tree(tree: dict[str, EntityNode]) -> str:
    """The tree, one line per entity, indented by depth (``/plots`` above ``/plots/tactile``, ...)."""
    lines, shown = [], set()
    for path, node in tree.items():
        parts = path.strip("/").split("/")
        for depth in range(len(parts) - 1):  # parents without data of their own
            parent = "/".join(parts[: depth + 1])
            if parent not in shown and f"/{parent}" not in tree:
                shown.add(parent)
                lines.append(f"{'  ' * depth}{parts[depth]}/")
        what = f"{node.entries:4d} entries" if node.entries else "      static"
        name = f"{'  ' * (len(parts) - 1)}{parts[-1]}"
        lines.append(f"{name:<32} {what} {node.kib:9.1f} KiB")
    return "\n".join(lines)
