"""Progress of a long stage (data generation, evaluation, PPO training, oracle runs), also in a log file.

On a terminal it is a tqdm bar. When the stream is not a terminal (``erra-run`` sends each stage's
output to ``logs/<stage>.log``; ``make quickstart > log``) a bar prints nothing readable: carriage
returns overwrite one line, and nothing reaches the file for minutes. There ``Progress`` prints a
plain line instead: at the start, at the first item (the first ETA), then at most every
``every_s`` seconds, and at the end::

    [progress] eval erra: 120/340 trial (35.3%) | 0.42 trial/s | elapsed 4:45 | ETA 8:43 | ok=95%

The mode comes from ``ERRA_PROGRESS`` (``auto``, the default: bar on a terminal, lines elsewhere;
``bar``; ``lines``; ``off``), the line interval from ``ERRA_PROGRESS_EVERY_S`` (default 30 s).
Pure Python (tqdm is imported only for a bar), so every layer may use it.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import TextIO

MODES = ("auto", "bar", "lines", "off")
MODE_ENV = "ERRA_PROGRESS"
EVERY_ENV = "ERRA_PROGRESS_EVERY_S"
DEFAULT_EVERY_S = 30.0
LINE_PREFIX = "[progress]"


def format_duration(seconds: float) -> str:
    """Seconds -> ``M:SS`` or ``H:MM:SS`` (``?`` when unknown or infinite)."""
    if seconds != seconds or seconds in (float("inf"), float("-inf")) or seconds < 0:
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _env_mode() -> str:
    mode = os.environ.get(MODE_ENV, "auto").strip().lower() or "auto"
    if mode not in MODES:
        raise ValueError(f"{MODE_ENV} must be one of {MODES}, got {mode!r}")
    return mode


def _env_every_s() -> float:
    raw = os.environ.get(EVERY_ENV, "").strip()
    if not raw:
        return DEFAULT_EVERY_S
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{EVERY_ENV} must be a number of seconds, got {raw!r}") from None
    if value < 0:
        raise ValueError(f"{EVERY_ENV} must be >= 0, got {raw!r}")
    return value


class Progress:
    """Counts the items of a stage and reports done/total, rate and ETA.

    Args:
        total: items the stage has in all (including ``initial``).
        desc: what is counted, shown first (``"eval erra"``).
        unit: the item's name (``"ep"``, ``"trial"``, ``"step"``).
        initial: items already done before this run (a resume); they count towards done/total but
            not towards the rate.
        enabled: ``False`` prints nothing (like ``mode="off"``).
        mode: ``auto``, ``bar``, ``lines`` or ``off``; default: ``ERRA_PROGRESS`` or ``auto``.
        every_s: seconds between plain lines; default: ``ERRA_PROGRESS_EVERY_S`` or 30.
        stream: where it writes; default ``sys.stderr``.
        clock: seconds, monotonic (tests pass a fake one).
    """

    def __init__(
        self,
        total: int,
        desc: str,
        *,
        unit: str = "it",
        initial: int = 0,
        enabled: bool = True,
        mode: str | None = None,
        every_s: float | None = None,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if total < 0 or initial < 0 or initial > total:
            raise ValueError(f"need 0 <= initial <= total, got initial={initial}, total={total}")
        mode = _env_mode() if mode is None else mode
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.every_s = _env_every_s() if every_s is None else float(every_s)
        if self.every_s < 0:
            raise ValueError(f"every_s must be >= 0, got {every_s}")
        self.stream = sys.stderr if stream is None else stream
        if not enabled:
            mode = "off"
        elif mode == "auto":
            isatty = getattr(self.stream, "isatty", None)
            mode = "bar" if isatty is not None and isatty() else "lines"
        self.mode = mode
        self.total, self.desc, self.unit = int(total), desc, unit
        self.initial = self.n = int(initial)
        self.postfix: dict[str, object] = {}
        self._clock = clock
        self._t0 = clock()
        self._last_line = self._t0
        self._last_state: tuple = ()
        self._first_item_shown = False
        self._closed = False
        self._bar = None
        if mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(
                total=total, initial=initial, desc=desc, unit=unit, dynamic_ncols=True, file=self.stream
            )
        elif mode == "lines":
            self._write_line(self._t0)

    # -- numbers -------------------------------------------------------------------------------------
    @property
    def elapsed_s(self) -> float:
        return self._clock() - self._t0

    @property
    def rate(self) -> float:
        """Items per second in this run (the resumed ``initial`` items do not count)."""
        elapsed = self.elapsed_s
        return (self.n - self.initial) / elapsed if elapsed > 0 else 0.0

    @property
    def eta_s(self) -> float:
        """Seconds left at the current rate (``inf`` before the first item)."""
        left = self.total - self.n
        if left <= 0:
            return 0.0
        rate = self.rate
        return left / rate if rate > 0 else float("inf")

    def line(self) -> str:
        """The plain progress line for the current state."""
        pct = 100.0 * self.n / self.total if self.total else 100.0
        parts = [
            f"{LINE_PREFIX} {self.desc}: {self.n}/{self.total} {self.unit} ({pct:.1f}%)",
            f"{self.rate:.3g} {self.unit}/s",
            f"elapsed {format_duration(self.elapsed_s)}",
            f"ETA {format_duration(self.eta_s)}",
        ]
        if self.postfix:
            parts.append(" ".join(f"{k}={v}" for k, v in self.postfix.items()))
        return " | ".join(parts)

    # -- updates -------------------------------------------------------------------------------------
    def update(self, n: int = 1) -> None:
        """``n`` more items are done."""
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
        elif self.mode == "lines":
            now = self._clock()
            due = now - self._last_line >= self.every_s or self.n >= self.total
            if due or not self._first_item_shown:
                self._first_item_shown = True
                self._write_line(now)

    def set_postfix(self, **values: object) -> None:
        """Extra fields shown after the numbers (``ok="95%"``); shown with the next bar refresh or line."""
        self.postfix.update(values)
        if self._bar is not None:
            self._bar.set_postfix(self.postfix, refresh=False)

    def close(self) -> None:
        """Ends the bar, or prints the final line unless the last one already showed this state."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.mode == "lines" and self._last_state != (self.n, tuple(self.postfix.items())):
            self._write_line(self._clock())

    def _write_line(self, now: float) -> None:
        self._last_line = now
        self._last_state = (self.n, tuple(self.postfix.items()))
        self.stream.write(self.line() + "\n")
        self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
