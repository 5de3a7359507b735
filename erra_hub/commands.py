"""Running the project's console scripts from Python (recipes, DAgger): where they are, their flags, a
logged run that echoes progress, which options differ from a run's saved ones (resume checks), and the
machine they ran on.

Pure Python, beside ``core`` on the floor: every room may use it.
"""

from __future__ import annotations

import json
import os
import platform
import re
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

_BAR = re.compile(r"\d+/\d+ \[[^\]]*(<|,)")  # a tqdm bar: "845/2400 [11:22<23:22, 1.11step/s]"


def this_machine() -> str:
    """A short description of the machine running this (OS, architecture, CPU cores)."""
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPU cores"


def console_script(name: str) -> str:
    """The path of console script ``name`` beside this interpreter (the venv's), else ``name`` for PATH."""
    cand = Path(sys.executable).parent / name
    return str(cand) if cand.exists() else name


def cli_flags(args: dict[str, Any]) -> list[str]:
    """``{"policy.device": "cpu", "resume": True}`` -> ``["--policy.device=cpu", "--resume=true"]`` (dicts and
    lists as JSON)."""
    out = []
    for k, v in args.items():
        if isinstance(v, bool):
            v = str(v).lower()
        elif isinstance(v, (dict, list)):
            v = json.dumps(v)
        out.append(f"--{k}={v}")
    return out


def changed_options(
    saved: dict[str, Any], now: dict[str, Any], mutable: Iterable[str] = (), label: str = "saved"
) -> list[str]:
    """``"key: <label> <saved> vs now <now>"`` for every option (outside ``mutable``) that differs."""
    mutable = set(mutable)
    return [
        f"{k}: {label} {saved.get(k)!r} vs now {now.get(k)!r}"
        for k in sorted(set(saved) | set(now))
        if k not in mutable and saved.get(k) != now.get(k)
    ]


class ProgressEcho:
    """Echoes a command's progress to our own output, so that ``make quickstart > log`` shows it.

    The command's ``[progress]`` lines (rate, ETA; ``erra_hub.progress`` already spaces them out) and, at most
    every ``every_s`` seconds, the last tqdm bar of a LeRobot training, prefixed with ``name``.
    Everything still goes to the command's log file in full.
    """

    def __init__(self, name: str, every_s: float = 30.0):
        self.name, self.every_s, self.last = name, every_s, time.monotonic()

    def __call__(self, line: str) -> None:
        text = line.strip()
        if text.startswith("[progress]"):
            print(f"    {self.name}: {text}", flush=True)
        elif _BAR.search(text) and time.monotonic() - self.last >= self.every_s:
            self.last = time.monotonic()
            print(f"    {self.name}: [progress] {text}", flush=True)


def run_logged(cmd: list[str], log: Path, env: dict | None = None) -> None:
    """Runs ``cmd`` with its whole output appended to ``log`` and its progress echoed (``ProgressEcho``).

    Raises:
        RuntimeError: a non-zero exit, with the command and the tail of its log.
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    print(f"  $ {shlex.join(cmd)}", flush=True)
    with log.open("a") as f:
        f.write(f"$ {shlex.join(cmd)}\n")
        f.flush()
        # One BLAS/OpenMP thread per process unless the user says otherwise: small models on a busy
        # machine run many times slower when OpenMP threads spin against other processes.
        threads = {"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,  # universal newlines: a progress bar's \r updates arrive as lines
            errors="replace",
            env={**os.environ, **threads, **(env or {})},
        )
        echo = ProgressEcho(log.stem)
        try:
            for line in proc.stdout:
                f.write(line)
                echo(line)
        except BaseException:  # interrupted (or killed by a signal turned into an exception): stop it too
            stop_process(proc)
            raise
        finally:
            f.flush()
        proc.wait()
    if proc.returncode != 0:
        tail = "\n".join(log.read_text().splitlines()[-25:])
        raise RuntimeError(
            f"command failed (exit {proc.returncode}): {shlex.join(cmd)}\n--- {log} (tail) ---\n{tail}"
        )


def stop_process(proc: subprocess.Popen, grace_s: float = 30.0) -> None:
    """Stops a child the way Ctrl-C would (SIGINT: it saves what it can and stops its own workers), then
    SIGTERM, then SIGKILL, each after ``grace_s`` seconds. A run interrupted in our process would otherwise
    leave the command running on its own (only a terminal's Ctrl-C reaches the whole process group)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            continue


def stop_pool(pool) -> None:
    """Stops a ``ProcessPoolExecutor``'s workers now (an interrupt or a failure in the caller).

    Cancelling its futures is not enough: a worker finishes the call it is running, then the calls already
    queued to it, and both ``shutdown(wait=True)`` and the interpreter's exit wait for all of that.
    """
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())  # 3.12 / 3.13: no public API
    pool.shutdown(wait=False, cancel_futures=True)  # (it forgets its processes: read them first)
    for proc in procs:
        proc.terminate()
    deadline = time.monotonic() + 10
    for proc in procs:
        proc.join(timeout=max(0.0, deadline - time.monotonic()))
        # The pool's manager thread may reap the worker in its own join: ours then returns before that thread
        # records the exit code, and the worker reads as alive for a moment. Give it the GIL until it has.
        while proc.exitcode is None and time.monotonic() < deadline:
            time.sleep(0.01)
        if proc.exitcode is None:
            proc.kill()
            proc.join(timeout=1)
