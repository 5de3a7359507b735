"""The import contract between the rooms of ``erra_hub`` (read from the source: every import, lazy ones too).

    core  <-  sim  <-  tasks  <-  envs  <-  viz  <-  datasets | rl | eval  <-  hub | dagger  <-  recipe  <-  suite
        <-  scripts
    core  <-  policies  (a policy loads and runs without PyBullet)  <-  rl | eval | hub | lerobot_plugins

Each room imports only the rooms listed for it below; ``datasets``, ``rl`` and ``eval`` are siblings that do
not import each other; ``rl`` and ``eval`` are where policies meet environments. ``progress``,
``digests``, ``checkpoints`` and ``commands`` are pure-Python utilities beside ``core`` that every room may use.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "erra_hub"
FLOOR = {"core", "progress", "digests", "checkpoints", "commands"}
# ``import erra_hub`` (the package root, which registers the envs) counts as importing ``envs``.
ROOT = "__init__"

ALLOWED: dict[str, set[str]] = {
    "core": set(),
    "progress": set(),
    "digests": set(),
    "checkpoints": {"digests"},
    "commands": set(),
    "resources": {"datasets"},
    "sim": {"core"},
    "tasks": {"core", "sim"},
    "envs": {"core", "sim", "tasks"},
    "policies": {"core"},
    "viz": {"core", "sim", "tasks", "envs"},
    "datasets": {"core", "sim", "tasks", "envs"},
    "rl": {"core", "sim", "tasks", "envs", "policies"},
    "eval": {"core", "sim", "tasks", "envs", "policies", "viz"},
    "hub": {"core", "tasks", "envs", "policies"},
    "docs_results": {"eval"},
    "lerobot_plugins": {"envs", "policies"},
    "dagger": {"datasets", "rl", "policies", "envs", "tasks"},
    "recipe": {"datasets", "hub", "eval", "rl", "policies", "envs", "tasks", "dagger", "resources"},
    "suite": {"recipe", "eval"},
    "scripts": {
        "datasets",
        "rl",
        "eval",
        "hub",
        "recipe",
        "suite",
        "viz",
        "policies",
        "envs",
        "tasks",
        "sim",
        "dagger",
    },
    "__init__": {"envs"},
}


def room_of(module: str) -> str:
    """``erra_hub.sim.world`` -> ``sim``; ``erra_hub.recipe`` -> ``recipe``; ``erra_hub`` -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def project_imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every ``erra_hub`` import in a file (absolute and relative, at any depth)."""
    package = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if path.name == "__init__.py":
        package += ".__init__"
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the importing module's package
                base = package.split(".")[: -node.level]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            # ``from erra_hub import envs`` imports the room ``envs``.
            out += [(node.lineno, f"{mod}.{a.name}" if mod == "erra_hub" else mod) for a in node.names]
    return [(line, m) for line, m in out if m == "erra_hub" or m.startswith("erra_hub.")]


def violations() -> list[str]:
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent)
        room = room_of(".".join(rel.with_suffix("").parts))
        assert room in ALLOWED, f"{rel}: room {room!r} is not in the contract (tests/test_layers.py)"
        for line, module in project_imports(path):
            target = room_of(module)
            target = "envs" if target == ROOT else target
            if target != room and target not in ALLOWED[room] and not (target in FLOOR and room not in FLOOR):
                bad.append(f"{rel}:{line}: {room} imports {module} ({target} is not below {room})")
    return bad


def test_no_room_imports_upward_or_sideways():
    assert violations() == []


def test_core_is_pure_python_and_numpy():
    allowed = {"__future__", "dataclasses", "enum", "functools", "re", "numpy", "collections", "typing"}
    for path in sorted((PACKAGE / "core").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                assert top in allowed or name.startswith("erra_hub.core"), f"{path.name} imports {name}"


def test_the_checker_catches_an_upward_import(tmp_path, monkeypatch):
    """The contract test is not vacuous: a simulator module importing a task is reported."""
    fake = tmp_path / "erra_hub"
    (fake / "sim").mkdir(parents=True)
    (fake / "policies").mkdir()
    (fake / "sim" / "bad.py").write_text("from erra_hub.tasks.skills import oracle_action\n")
    (fake / "policies" / "bad.py").write_text("def f():\n    from ..sim import world\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", fake)
    found = violations()
    assert len(found) == 2
    assert "sim imports erra_hub.tasks.skills" in found[0] or "sim imports erra_hub.tasks.skills" in found[1]
    assert any("policies imports erra_hub.sim" in f for f in found)


def test_policies_and_the_floor_load_without_pybullet():
    """A policy loads and runs on a machine without the simulator: a fresh interpreter that hides PyBullet."""
    import subprocess

    code = (
        "import sys; sys.modules['pybullet'] = None; sys.modules['pybullet_data'] = None\n"
        "import erra_hub.core.camera, erra_hub.policies, erra_hub.policies.erra_coarse.modeling_erra_coarse\n"
        "import erra_hub.policies.erra_fine.modeling_erra_fine, erra_hub.policies.erra.modeling_erra\n"
        "assert 'erra_hub.sim' not in sys.modules and 'erra_hub.tasks' not in sys.modules, sorted(sys.modules)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)
