"""erra_hub.commands: stopping what a run started when the run is interrupted."""

import multiprocessing as mp
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import pytest

from erra_hub.commands import run_logged, stop_pool


def _write_after(path: str, seconds: float) -> None:
    time.sleep(seconds)
    with open(path, "a") as f:
        f.write("finished\n")


def test_stop_pool_stops_the_running_and_the_queued_calls(tmp_path):
    """Without it an interrupted caller's pool would play its running calls and the ones queued to it."""
    done = tmp_path / "done.txt"
    pool = ProcessPoolExecutor(2, mp_context=mp.get_context("spawn"))
    pool.submit(time.sleep, 0).result()  # the workers are up
    procs = list(pool._processes.values())
    for _ in range(6):
        pool.submit(_write_after, str(done), 1.0)
    time.sleep(0.3)  # the first two calls are running, the next ones queued
    stop_pool(pool)
    assert not [p for p in procs if p.is_alive()]
    time.sleep(1.5)  # a call that had survived would have written by now
    assert not done.exists()


CHILD = """
import signal, sys, time
def stop(*_):
    open(sys.argv[1], "w").write("stopped by SIGINT")
    sys.exit(130)
signal.signal(signal.SIGINT, stop)
print("[progress] child: 1/2", flush=True)
time.sleep(120)
"""


def test_an_interrupted_run_logged_stops_its_command_with_sigint(tmp_path, monkeypatch):
    """erra-run stopped (SIGINT or an exception) stops the stage's command too, as Ctrl-C would: else it keeps
    running alone, writing into the stage's folders while a rerun starts another one."""
    marker, log = tmp_path / "stopped.txt", tmp_path / "logs" / "child.log"
    started = []
    real_popen = subprocess.Popen

    def popen(*args, **kwargs):
        proc = real_popen(*args, **kwargs)
        started.append(proc)
        return proc

    monkeypatch.setattr(subprocess, "Popen", popen)
    old = signal.signal(signal.SIGALRM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    signal.setitimer(signal.ITIMER_REAL, 3.0)  # the interrupt, while run_logged reads the child's output
    try:
        with pytest.raises(KeyboardInterrupt):
            run_logged([sys.executable, "-c", CHILD, str(marker)], log)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    (proc,) = started
    try:
        assert proc.poll() == 130 and marker.read_text() == "stopped by SIGINT"
        assert "[progress] child: 1/2" in log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
