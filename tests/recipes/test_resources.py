"""erra-run says what a run needs of the disk and memory before its first stage, and refuses without it."""

from __future__ import annotations

import pytest
from test_recipe import MICRO

from erra_hub import resources


def test_a_run_prints_what_it_needs_and_starts(fake_recipe, capsys):
    fake, make = fake_recipe
    make(MICRO).run()
    out = capsys.readouterr().out
    assert "resources: about " in out and "GB free" in out and "GB available" in out
    assert fake.calls  # the stages ran


@pytest.mark.parametrize("short", ["disk", "memory"])
def test_a_machine_without_enough_is_refused_before_anything_runs(fake_recipe, monkeypatch, tmp_path, short):
    fake, make = fake_recipe
    monkeypatch.setattr(resources, "_free_disk", lambda path: 10**6 if short == "disk" else 10**15)
    monkeypatch.setattr(resources, "_available_memory", lambda: 10**6 if short == "memory" else 10**15)
    with pytest.raises(RuntimeError, match=rf"not enough for this run: it needs [0-9.]+ GB of {short}"):
        make(MICRO).run()
    assert fake.calls == [] and not (tmp_path / "out" / "data").exists()
    monkeypatch.setenv(resources.SKIP_ENV, "1")
    make(MICRO).run()
    assert "erra-generate" in fake.calls


def test_what_is_done_needs_nothing_more(fake_recipe, monkeypatch):
    _, make = fake_recipe
    make(MICRO).run()
    monkeypatch.setattr(resources, "_free_disk", lambda path: 0)
    monkeypatch.setattr(resources, "_available_memory", lambda: 0)
    make(MICRO).run()  # every stage is done: generation and trainings need no more disk or memory


def test_the_needs_grow_with_the_data_and_the_trainings_at_once():
    one = resources.run_needs(100, generate=True, trainings_at_once=1, train=True)
    assert (
        resources.run_needs(200, generate=True, trainings_at_once=1, train=True).disk_bytes
        == 2 * one.disk_bytes
    )
    assert (
        resources.run_needs(100, generate=True, trainings_at_once=2, train=True).memory_bytes
        == 2 * one.memory_bytes
    )
    assert resources.run_needs(100, generate=False, trainings_at_once=2, train=False).disk_bytes == 0


def test_the_frame_cache_needs_no_more_than_the_decoded_data():
    small = resources.run_needs(2, generate=True, trainings_at_once=2, train=True)
    assert small.memory_bytes == 2 * (
        resources.TRAINING_PROCESS_BYTES + 2 * resources.DECODED_BYTES_PER_EPISODE
    )
    big = resources.run_needs(5100, generate=True, trainings_at_once=2, train=True)
    from erra_hub.datasets.frame_cache import cache_bytes_from_env

    assert big.memory_bytes == 2 * (
        resources.TRAINING_PROCESS_BYTES + cache_bytes_from_env()
    )  # the budget caps it
