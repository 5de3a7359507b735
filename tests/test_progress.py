"""The shared progress helper: plain lines with done/total, rate and ETA when the stream is a file."""

import io

import pytest

from erra_hub.progress import LINE_PREFIX, Progress, format_duration


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def _lines(stream: io.StringIO) -> list[str]:
    return stream.getvalue().splitlines()


def test_format_duration():
    assert format_duration(0) == "0:00"
    assert format_duration(65.4) == "1:05"
    assert format_duration(3 * 3600 + 7 * 60 + 9) == "3:07:09"
    assert format_duration(float("inf")) == "?"
    assert format_duration(float("nan")) == "?"


def test_lines_in_a_file_carry_done_total_rate_and_eta():
    clock, out = FakeClock(), io.StringIO()
    p = Progress(10, "eval erra", unit="trial", stream=out, every_s=30, clock=clock)
    assert p.mode == "lines"  # a StringIO is not a terminal
    clock.t += 2.0
    p.update()  # first item: a line with the first ETA
    for _ in range(3):  # 6 s later, within the 30 s interval: no line
        clock.t += 2.0
        p.update()
    clock.t += 30.0
    p.set_postfix(ok="100%")
    p.update()  # 5 done after 38 s, 36 s after the previous line
    p.close()
    lines = _lines(out)
    assert lines[0] == f"{LINE_PREFIX} eval erra: 0/10 trial (0.0%) | 0 trial/s | elapsed 0:00 | ETA ?"
    assert lines[1] == f"{LINE_PREFIX} eval erra: 1/10 trial (10.0%) | 0.5 trial/s | elapsed 0:02 | ETA 0:18"
    assert lines[2] == (
        f"{LINE_PREFIX} eval erra: 5/10 trial (50.0%) | 0.132 trial/s | elapsed 0:38 | ETA 0:38 | ok=100%"
    )
    assert len(lines) == 3  # close adds no line: the last one already shows this state


def test_the_last_item_prints_and_close_does_not_repeat_it():
    clock, out = FakeClock(), io.StringIO()
    p = Progress(3, "gen", unit="ep", stream=out, every_s=1e9, clock=clock)
    for _ in range(3):
        clock.t += 1.0
        p.update()
    p.close()
    p.close()
    lines = _lines(out)
    assert [line.split(": ")[1].split(" ")[0] for line in lines] == ["0/3", "1/3", "3/3"]
    assert "ETA 0:00" in lines[-1]


def test_resumed_items_count_towards_done_but_not_the_rate():
    clock, out = FakeClock(), io.StringIO()
    p = Progress(100, "gen", unit="ep", initial=60, stream=out, clock=clock)
    clock.t += 10.0
    p.update(4)
    assert p.rate == pytest.approx(0.4)
    assert p.eta_s == pytest.approx(90.0)
    assert "64/100 ep (64.0%)" in _lines(out)[-1]


def test_bar_on_a_terminal_and_off_prints_nothing(monkeypatch):
    tty = Tty()
    bar = Progress(5, "oracle", unit="ep", stream=tty)
    bar.update(5)
    bar.close()
    assert bar.mode == "bar" and "5/5" in tty.getvalue() and LINE_PREFIX not in tty.getvalue()
    for kwargs in ({"enabled": False}, {"mode": "off"}):
        out = io.StringIO()
        p = Progress(5, "x", stream=out, **kwargs)
        p.update(5)
        p.close()
        assert out.getvalue() == ""
    monkeypatch.setenv("ERRA_PROGRESS", "lines")
    assert Progress(5, "x", stream=Tty()).mode == "lines"  # forced, even on a terminal


def test_environment_variables_are_checked(monkeypatch):
    monkeypatch.setenv("ERRA_PROGRESS_EVERY_S", "5")
    assert Progress(1, "x", stream=io.StringIO()).every_s == 5.0
    monkeypatch.setenv("ERRA_PROGRESS_EVERY_S", "soon")
    with pytest.raises(ValueError, match="ERRA_PROGRESS_EVERY_S must be a number"):
        Progress(1, "x", stream=io.StringIO())
    monkeypatch.delenv("ERRA_PROGRESS_EVERY_S")
    monkeypatch.setenv("ERRA_PROGRESS", "loud")
    with pytest.raises(ValueError, match="ERRA_PROGRESS must be one of"):
        Progress(1, "x", stream=io.StringIO())
    with pytest.raises(ValueError, match="initial <= total"):
        Progress(3, "x", initial=4, mode="off")
