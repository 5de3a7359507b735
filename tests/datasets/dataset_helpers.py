"""Constants and the CLI runner shared by the dataset tests (imported by conftest.py and the tests)."""

from __future__ import annotations

# Short tasks (one scene each) plus one long task, so that episodes have several decisions.
TASKS = "open_drawer,grasp_knife,put_into_drawer"
EPISODES = 2


def run_cli(*args: str) -> int:
    from erra_hub.scripts.erra_generate import main

    return main(["--progress", "false", *args])
