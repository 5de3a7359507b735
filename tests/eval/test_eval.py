import hashlib
import json
import os

import pytest

from erra_hub.core.actions import TRAVEL_Z_INDEX, Z_LEVELS, pose_to_action
from erra_hub.core.language import DONE
from erra_hub.envs.episode import Episode
from erra_hub.eval.agents import ErraAgent, InferAllAgent, OraclePlanner, OracleSkills
from erra_hub.eval.instructions import InstructionFile, make_instruction
from erra_hub.eval.perturbations import HumanAdd, Slip
from erra_hub.eval.report import build_report, wilson_interval
from erra_hub.eval.runner import EvalConfig, evaluate
from erra_hub.sim.world import World


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


class AlwaysDone:
    def next_step(self, episode, instruction, obs):
        return DONE


class WrongFirstStep(OraclePlanner):
    def plan(self, episode, instruction, obs):
        plan = super().plan(episode, instruction, obs)
        return ["Close the drawer", *plan[1:]]


def test_oracle_sides_succeed_and_always_done_fails(world):
    for task_id, seed in (("put_into_drawer", 1), ("clean_table", 3)):
        ep = Episode(world, task_id, seed)
        r = ErraAgent(OraclePlanner(), OracleSkills(), stop_at_first_mistake=True).run(ep, ep.instruction)
        assert r.plan_correct and r.success and r.steps[-1] == DONE
        ep = Episode(world, task_id, seed)
        r = ErraAgent(AlwaysDone(), OracleSkills()).run(ep, ep.instruction)
        assert not r.plan_correct and not r.success and r.steps == [DONE]


def test_infer_all_with_wrong_first_step_fails(world):
    ep = Episode(world, "clean_table", 1)
    r = InferAllAgent(WrongFirstStep(), OracleSkills(), stop_at_first_mistake=True).run(ep, ep.instruction)
    assert not r.plan_correct and not r.success
    ep = Episode(world, "clean_table", 1)
    r = InferAllAgent(OraclePlanner(), OracleSkills()).run(ep, ep.instruction)
    assert r.plan_correct and r.success


class FramesSeen(OraclePlanner):
    """The oracle's steps, keeping the frames the planner was shown."""

    def __init__(self):
        self.frames = []

    def next_step(self, episode, instruction, obs):
        self.frames.append((obs.depth_m.copy(), obs.tactile))
        return super().next_step(episode, instruction, obs)


class ReadsFrames(OracleSkills):
    needs_observation = True  # as a learned motor policy: a frame after every primitive


def test_oracle_skills_render_once_per_step_and_the_planner_sees_the_same_frames(world, monkeypatch):
    renders = []
    observe = Episode.observe
    monkeypatch.setattr(Episode, "observe", lambda self: renders.append(1) or observe(self))
    seen = {}
    for executor in (OracleSkills(), ReadsFrames()):
        renders.clear()
        ep, planner = Episode(world, "put_into_drawer", 2), FramesSeen()
        r = ErraAgent(planner, executor).run(ep, ep.instruction)
        seen[executor.needs_observation] = (planner.frames, r.steps, r.success, ep.primitives, len(renders))
    (f_once, steps, ok, prims, n_once), (f_every, steps2, ok2, prims2, n_every) = seen[False], seen[True]
    assert ok and ok2 and steps == steps2 and prims == prims2
    assert len(f_once) == len(f_every) == len(steps)
    for (d1, t1), (d2, t2) in zip(f_once, f_every, strict=True):
        assert t1 == t2 and (d1 == d2).all()  # noisy frames, identical: the noise is seeded by the step count
    assert n_once == len(steps) and n_every == prims + 1  # one per decision vs one per primitive


SLIP_SEED = 5


def test_slip_drops_the_object_and_the_closed_loop_recovers(world):
    # Where the dropped can lands is chaotic: in about a third of the seeds it ends up leaning on the
    # drawer, where no top-down grasp reaches it. This seed's drop lands it upright.
    ep = Episode(world, "put_into_drawer", SLIP_SEED)
    slip = Slip(seed=SLIP_SEED, p=1.0, max_slips=1)
    r = ErraAgent(OraclePlanner(), OracleSkills()).run(ep, ep.instruction, slip)
    assert any(e.startswith("slip:") for e in r.events)
    assert r.steps.count("Grasp the " + ep.task.slot_name(world)) >= 2  # re-grasped after the slip
    assert r.success and r.recovered
    # Infer-all cannot replan: after the same slip its fixed plan fails.
    ep = Episode(world, "put_into_drawer", SLIP_SEED)
    r = InferAllAgent(OraclePlanner(), OracleSkills()).run(
        ep, ep.instruction, Slip(seed=SLIP_SEED, p=1.0, max_slips=1)
    )
    assert r.events and not r.success


def test_human_add_puts_a_new_object_and_the_loop_handles_it(world):
    ep = Episode(world, "clean_table", 3)
    n0 = len(ep.task.spec.trash)
    pert = HumanAdd(seed=3, task_id="clean_table")
    r = ErraAgent(OraclePlanner(), OracleSkills()).run(ep, ep.instruction, pert)
    assert len(ep.task.spec.trash) == n0 + 1 and any(e.startswith("human_add:") for e in r.events)
    assert r.success and r.steps.count("Grasp an object") == n0 + 1


def test_instruction_splits_and_user_file(tmp_path):
    base = "Please put the can into the drawer"
    assert make_instruction("seen", base, "put_into_drawer", "can", 1) == base
    verb = make_instruction("unseen_verb", base, "put_into_drawer", "can", 1)
    assert verb.split()[1] in ("move", "place", "pick") and "can" in verb
    noun = make_instruction("unseen_noun", base, "put_into_drawer", "can", 1)
    assert noun.split()[1] == "put" and noun.split()[3] in ("jar", "cola")
    f = tmp_path / "phr.json"
    f.write_text(
        json.dumps({"instructions": {"put_into_drawer": ["Stash the {obj} away"]}, "nouns": {"can": ["tin"]}})
    )
    uf = InstructionFile.load(f)
    assert make_instruction("seen", base, "put_into_drawer", "can", 1, uf) == "Stash the tin away"
    for bad in ({"instructions": {"fly": ["x"]}}, {"instructions": {"open_drawer": []}}, {"nope": 1}):
        f.write_text(json.dumps(bad))
        with pytest.raises(ValueError):
            InstructionFile.load(f)


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(500, 500)
    assert hi == 1.0 and lo == pytest.approx(0.99238, abs=1e-4)


def test_report_schema():
    rows = [
        {"task_id": "open_drawer", "plan_success": True, "task_success": True, "decisions": 2, "wall_s": 1.0},
        {
            "task_id": "open_drawer",
            "plan_success": True,
            "task_success": False,
            "decisions": 2,
            "wall_s": 1.0,
        },
        {
            "task_id": "clean_table",
            "plan_success": False,
            "task_success": False,
            "decisions": 5,
            "wall_s": 2.0,
        },
    ]
    rep = build_report(rows, {"agent": "erra", "split": "seen"})
    t = rep["tasks"]["open_drawer"]
    assert (
        t["family"] == "short" and t["trials"] == 2 and t["plan_success"] == 1.0 and t["task_success"] == 0.5
    )
    assert set(rep["families"]) == {"short", "long", "total"}
    assert rep["families"]["total"]["plan_success"] == pytest.approx(2 / 3)
    for key in ("plan_ci95", "task_ci95", "mean_steps"):
        assert key in t


def test_evaluate_end_to_end_with_oracle_sides_and_resume(tmp_path):
    cfg = EvalConfig(
        tasks=("open_drawer", "grasp_round"), trials_per_task=1, workers=1, out=str(tmp_path / "ev")
    )
    rep = evaluate(cfg)
    assert rep["families"]["total"]["plan_success"] == 1.0 and rep["families"]["total"]["task_success"] == 1.0
    for name in ("report.json", "report.md", "per_task.png", "trials.jsonl"):
        assert (tmp_path / "ev" / name).exists()
    lines = (tmp_path / "ev" / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 2
    evaluate(cfg)  # resumed: nothing re-run, nothing duplicated
    assert len((tmp_path / "ev" / "trials.jsonl").read_text().splitlines()) == 2
    other = EvalConfig(tasks=("open_drawer",), trials_per_task=1, workers=1, split="unseen_verb", out=cfg.out)
    with pytest.raises(ValueError, match="different evaluation run"):
        evaluate(other)


class FailsToOpenTheDrawer(OracleSkills):
    """A motor policy that is flawless except that it never opens the drawer: it stays at the travel height."""

    name = "fails_open_drawer"

    def action(self, episode, ctx, k, obs):
        if ctx.step.text == "Open the drawer":
            return pose_to_action(0.44, 0.0, Z_LEVELS[TRAVEL_Z_INDEX], 0.0, False)
        return super().action(episode, ctx, k, obs)


def test_failing_motor_policy_gives_plan_success_without_task_success(tmp_path, monkeypatch):
    """Plan success uses oracle skills, task success the given motor policy: the two are told apart."""
    import erra_hub.eval.runner as runner

    monkeypatch.setattr(runner, "load_sides", lambda cfg: (OraclePlanner(), FailsToOpenTheDrawer(), {}))
    cfg = EvalConfig(
        tasks=("open_drawer", "grasp_knife"), trials_per_task=1, workers=1, out=str(tmp_path / "ev")
    )
    rep = evaluate(cfg)
    drawer, knife = rep["tasks"]["open_drawer"], rep["tasks"]["grasp_knife"]
    assert drawer["plan_success"] == 1.0 and drawer["task_success"] == 0.0
    assert knife["plan_success"] == 1.0 and knife["task_success"] == 1.0  # the other skills still work
    assert rep["families"]["total"]["plan_success"] == 1.0 and rep["families"]["total"]["task_success"] == 0.5
    row = next(
        json.loads(line)
        for line in (tmp_path / "ev" / "trials.jsonl").read_text().splitlines()
        if '"open_drawer"' in line
    )
    # The planner kept asking for the drawer to be opened until the decision budget ran out; it never said Done.
    assert row["plan_steps"][-1] == DONE and DONE not in row["steps"]
    assert set(row["steps"]) == {"Open the drawer"}


def test_resume_refuses_a_ledger_written_by_other_weights(tmp_path, monkeypatch):
    import erra_hub.eval.runner as runner

    cfg = EvalConfig(tasks=("open_drawer",), trials_per_task=1, workers=1, out=str(tmp_path / "ev"))
    monkeypatch.setattr(runner, "side_weights", lambda cfg: {"fine_sha256": "a" * 64})
    rep = evaluate(cfg)
    assert rep["weights"] == {"fine_sha256": "a" * 64}
    evaluate(cfg)  # the same weights: resumed
    monkeypatch.setattr(runner, "side_weights", lambda cfg: {"fine_sha256": "b" * 64})
    with pytest.raises(ValueError, match="evaluation of other weights.*use another --out"):
        evaluate(cfg)
    assert len((tmp_path / "ev" / "trials.jsonl").read_text().splitlines()) == 1


def test_side_weights_hash_the_loaded_file(tmp_path):
    from erra_hub.digests import file_sha256
    from erra_hub.eval.runner import side_weights
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    ErraFinePolicy(ErraFineConfig(preset="paper")).save_pretrained(tmp_path / "fine")
    sha = file_sha256(tmp_path / "fine" / "model.safetensors")
    assert side_weights(EvalConfig(fine=str(tmp_path / "fine"))) == {"fine_sha256": sha}
    assert side_weights(EvalConfig()) == {}
    with pytest.raises(ValueError, match="cannot find the weights of 'lab/not-pushed'"):
        side_weights(EvalConfig(coarse="lab/not-pushed"))


def test_bad_input_errors_before_any_episode(tmp_path):
    with pytest.raises(ValueError, match="split"):
        EvalConfig(tasks=("open_drawer",), split="unseen_adverb").validate()
    with pytest.raises(ValueError, match="agent"):
        EvalConfig(tasks=("open_drawer",), agent="saycan").validate()
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    ErraFinePolicy(ErraFineConfig(preset="paper")).save_pretrained(tmp_path / "fine")
    with pytest.raises(ValueError, match="'erra_fine' checkpoint"):
        evaluate(
            EvalConfig(
                coarse=str(tmp_path / "fine"),
                tasks=("open_drawer",),
                trials_per_task=1,
                workers=1,
                out=str(tmp_path / "ev"),
            )
        )
    assert not (tmp_path / "ev" / "trials.jsonl").exists()


def test_the_driver_checks_the_checkpoints_from_their_configs_without_importing_lerobot(tmp_path):
    """``check_sides`` (what the driver runs before any episode) reads ``config.json`` only: wrong types and a
    planner of the wrong plan mode are refused, a touch-less planner is the no_touch variant, and nothing of
    LeRobot is imported (its imports are the ~10 s that only the workers pay)."""
    import subprocess
    import sys

    def saved(name: str, **config) -> str:
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps(config))
        return str(tmp_path / name)

    fine = saved("fine", type="erra_fine")
    (tmp_path / "fine" / "model.safetensors").write_bytes(b"weights")
    touchless = saved("touchless", type="erra_coarse", plan_mode="next_step", use_tactile=False)
    infer_all = saved("infer_all", type="erra_coarse", plan_mode="infer_all", use_tactile=True)
    script = f"""
import json, sys
from erra_hub.eval.runner import EvalConfig, check_sides, side_weights
out = {{"no_touch": check_sides(EvalConfig(coarse={touchless!r}, fine={fine!r}))}}
out["weights"] = side_weights(EvalConfig(fine={fine!r}))
for name, cfg in (("coarse_is_fine", EvalConfig(coarse={fine!r})), ("fine_is_coarse", EvalConfig(fine={touchless!r})),
                  ("mode", EvalConfig(coarse={infer_all!r})), ("missing", EvalConfig(fine={str(tmp_path / "none")!r}))):
    try:
        check_sides(cfg)
        out[name] = "accepted"
    except ValueError as e:
        out[name] = str(e)
out["lerobot_imported"] = sorted(m for m in sys.modules if m.split(".")[0] in ("lerobot", "torch", "peft"))
print(json.dumps(out))
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    out = json.loads(run.stdout)
    assert out["no_touch"] == {"variant": "no_touch"}
    assert out["weights"] == {"fine_sha256": hashlib.sha256(b"weights").hexdigest()}
    assert "is an 'erra_fine' checkpoint, but an 'erra_coarse' policy" in out["coarse_is_fine"]
    assert "is an 'erra_coarse' checkpoint, but an 'erra_fine' policy" in out["fine_is_coarse"]
    assert "--agent erra needs a next_step planner" in out["mode"]
    assert out["missing"].startswith("cannot load a policy config")
    assert out["lerobot_imported"] == []


def test_a_worker_that_cannot_load_a_policy_stops_the_run_with_the_reason(tmp_path):
    """The driver checks configs only; a checkpoint whose weights do not load fails in the pool's workers,
    and the run stops with that reason instead of scoring every trial as a crash. Nothing is recorded."""
    from erra_hub.eval.runner import WorkerInitError
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    ErraFinePolicy(ErraFineConfig(preset="paper")).save_pretrained(tmp_path / "fine")
    (tmp_path / "fine" / "model.safetensors").write_bytes(b"not a safetensors file")
    cfg = EvalConfig(
        fine=str(tmp_path / "fine"),
        tasks=("open_drawer",),
        trials_per_task=2,
        workers=2,
        out=str(tmp_path / "ev"),
    )
    with pytest.raises(WorkerInitError, match="an evaluation worker could not start: .*Error"):
        evaluate(cfg)
    assert (tmp_path / "ev" / "trials.jsonl").read_text() == ""


def test_erra_eval_cli_exit_code_2(capsys):
    from erra_hub.scripts.erra_eval import main

    with pytest.raises(SystemExit) as e:
        main(["--tasks", "fly"])
    assert e.value.code == 2


def test_rerun_save_writes_one_recording_per_trial(tmp_path):
    cfg = EvalConfig(
        tasks=("grasp_knife",),
        trials_per_task=1,
        workers=1,
        out=str(tmp_path / "ev"),
        rerun_save=str(tmp_path / "rrd"),
    )
    evaluate(cfg)
    files = list((tmp_path / "rrd").glob("*.rrd"))
    assert [f.name for f in files] == ["grasp_knife_seed1.rrd"] and files[0].stat().st_size > 10_000


def test_plan_only_never_runs_the_motor_policy(tmp_path, monkeypatch):
    """``--plan-only``: plan success is measured, the motor policy never acts, task success is "not measured"."""
    import erra_hub.eval.runner as runner

    class MustNotAct(OracleSkills):
        def action(self, episode, ctx, k, obs):
            raise AssertionError("plan-only ran the motor policy")

    monkeypatch.setattr(runner, "load_sides", lambda cfg: (OraclePlanner(), MustNotAct(), {}))
    cfg = EvalConfig(
        tasks=("open_drawer",), trials_per_task=2, workers=1, out=str(tmp_path / "ev"), plan_only=True
    )
    rep = evaluate(cfg)
    tot = rep["families"]["total"]
    assert rep["plan_only"] and tot["plan_success"] == 1.0
    assert tot["task_success"] is None and tot["task_ci95"] is None
    md = (tmp_path / "ev" / "report.md").read_text()
    assert "not run: --plan-only" in md and "| 100.0% | - |" in md


def _trials_by_key(out) -> dict:
    from erra_hub.eval.runner import done_trials

    return {k: {f: v for f, v in row.items() if f != "wall_s"} for k, row in done_trials(out).items()}


def _without_timing(report: dict) -> dict:
    drop = ("mean_episode_s",)
    strip = lambda rates: {k: v for k, v in rates.items() if k not in drop}  # noqa: E731
    rep = {k: v for k, v in report.items() if k != "cost"}
    rep["tasks"] = {t: strip(r) for t, r in report["tasks"].items()}
    rep["families"] = {f: strip(r) for f, r in report["families"].items()}
    return rep


def test_two_shards_and_the_merge_give_the_unsharded_report_trial_for_trial(tmp_path, capsys):
    from erra_hub.eval.runner import ledger_path

    common = dict(tasks=("open_drawer", "grasp_round"), trials_per_task=3, workers=1, perturbation="slip")
    whole = evaluate(EvalConfig(**common, out=str(tmp_path / "whole")))
    sharded = tmp_path / "sharded"
    shards = [EvalConfig(**common, out=str(sharded), num_shards=2, shard_index=i) for i in (0, 1)]
    assert evaluate(shards[0]) is None  # a shard writes no report
    assert not (sharded / "report.json").exists()
    assert "3 of the evaluation's 6 trials are not done yet" in capsys.readouterr().out
    first = ledger_path(shards[0]).read_text().splitlines()
    assert len(first) == 3  # round robin over the task-major trial list: both tasks in each shard
    assert {json.loads(r)["task_id"] for r in first} == {"open_drawer", "grasp_round"}
    evaluate(shards[1])
    evaluate(shards[0])  # a requeued shard job: nothing re-run, nothing duplicated
    assert ledger_path(shards[0]).read_text().splitlines() == first
    merged = evaluate(EvalConfig(**common, out=str(sharded)))  # the merge: same flags, no shard flags
    assert not (sharded / "trials.jsonl").read_text()  # it ran no trial: the shards did all of them
    assert _trials_by_key(sharded) == _trials_by_key(tmp_path / "whole")
    assert _without_timing(merged) == _without_timing(whole)
    md = lambda d: [ln for ln in (d / "report.md").read_text().splitlines() if not ln.startswith("Cost")]  # noqa: E731
    assert md(sharded) == md(tmp_path / "whole")


def test_a_shard_of_another_evaluation_or_out_of_range_is_refused(tmp_path):
    base = dict(tasks=("open_drawer",), trials_per_task=2, workers=1, out=str(tmp_path / "ev"))
    with pytest.raises(ValueError, match="--shard-index must be in \\[0, 1\\]"):
        EvalConfig(**base, num_shards=2, shard_index=2).validate()
    with pytest.raises(ValueError, match="--num-shards must be >= 1"):
        EvalConfig(**base, num_shards=0).validate()
    evaluate(EvalConfig(**base, num_shards=2, shard_index=0))
    with pytest.raises(ValueError, match="different evaluation run"):
        evaluate(EvalConfig(**{**base, "seed_start": 7}, num_shards=2, shard_index=1))


def test_sigint_stops_the_workers_and_the_run_resumes(tmp_path):
    """SIGINT to erra-eval alone (``kill -INT``, erra-run stopped): it exits 130 with its workers stopped,
    instead of playing every submitted trial first; the same command then plays only the missing trials."""
    import signal
    import subprocess
    import sys
    import time

    import psutil

    out = tmp_path / "ev"
    cmd = [sys.executable, "-m", "erra_hub.scripts.erra_eval", "--tasks", "open_drawer"]
    cmd += ["--trials-per-task", "10", "--workers", "2", "--out", str(out)]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    env.pop("PYTEST_CURRENT_TEST", None)
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    ledger = out / "trials.jsonl"
    deadline, workers = time.monotonic() + 240, []
    while time.monotonic() < deadline and proc.poll() is None:
        if ledger.exists() and ledger.read_text().strip():
            kids = psutil.Process(proc.pid).children(recursive=True)
            workers = [c for c in kids if "spawn_main" in " ".join(c.cmdline())]
            os.kill(proc.pid, signal.SIGINT)
            break
        time.sleep(0.05)
    _, err = proc.communicate(timeout=120)
    assert workers and proc.returncode == 130, err[-2000:]
    assert "interrupted" in err
    assert not [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    played = len(ledger.read_text().splitlines())
    assert 1 <= played <= 4  # the trials being played when it stopped, at most; none of the queued ones
    rerun = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    rows = [json.loads(line) for line in ledger.read_text().splitlines()]
    assert len(rows) == 10 and len({(r["task_id"], r["seed"]) for r in rows}) == 10
