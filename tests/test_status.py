"""`flywheel status`: the workspace's contents and its unfinished work, each with the command that finishes it."""

from __future__ import annotations

import fcntl
import json
import os
import re
import shlex
from pathlib import Path

from flywheel.iteration import IterationPlan, IterationState
from flywheel.rig.journal import SessionJournal
from flywheel.status import workspace_status
from flywheel.store.records import Lineage
from flywheel.store.store import Store
from flywheel.train import run_lock


def status(workspace):
    with Store.open(workspace / "datasets") as store:
        return workspace_status(store, workspace / "policies")


def test_an_interrupted_training_run_is_listed_with_the_command_that_resumes_it(workspace, long_source,
                                                                               flywheel_process):
    assert flywheel_process("datasets", "add", "D", str(long_source), cwd=workspace).returncode == 0
    quiet = flywheel_process("status", cwd=workspace)
    assert quiet.returncode == 0 and "datasets  1 (1 version, " in quiet.stdout
    assert "nothing running or interrupted" in quiet.stdout
    train = ["train", "lstm", "--data", "D", "--into", "hand", "--steps", "6", "--batch-size", "2", "--seed", "3",
             "--checkpoint-every", "2"]
    killed = flywheel_process(*train, cwd=workspace, env={"FLYWHEEL_TEST_CRASH_AT": "train-step-5"})
    assert killed.returncode == -9
    (run,) = status(workspace).unfinished
    assert (run.kind, run.state) == ("training", "interrupted")
    assert run.what == "lstm into hand on D@v1: checkpoint at step 4" and run.bytes > 0
    shown = flywheel_process("status", cwd=workspace)
    assert f"at {run.path} (" in shown.stdout and "policies  0 (0 versions, 0 B)" in shown.stdout
    command = shlex.split(run.finish)  # the run's own number of steps, recorded with its checkpoint
    assert command[command.index("--steps") + 1] == "6"
    recorded = Path(run.path) / (Path(run.path) / "latest").read_text().strip() / "run.json"
    older = {k: v for k, v in json.loads(recorded.read_text()).items() if k != "steps"}
    recorded.write_text(json.dumps(older))  # as runs before the steps were recorded
    assert "--steps N --resume" in status(workspace).unfinished[0].finish
    recorded.write_text(json.dumps({**older, "steps": 6}))
    fd = os.open(run_lock(Path(run.path)), os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)  # as a live `flywheel train` of this run holds it
    try:
        assert [(u.kind, u.state) for u in status(workspace).unfinished] == [("training", "running")]
        twice = flywheel_process(*command[1:], cwd=workspace)  # a second process would overwrite its checkpoints
        assert twice.returncode == 6 and "another `flywheel train` of this run is in progress" in twice.stderr
    finally:
        os.close(fd)
    assert command[:2] == ["flywheel", "train"] and "--seed" in command and "--resume" in command
    resumed = flywheel_process(*command[1:], "--json", cwd=workspace)  # the command it gives does resume the run
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads(resumed.stdout)["resumed"] is True and status(workspace).unfinished == []
    assert status(workspace).policy_bytes == sum(p.stat().st_size for p in (workspace / "policies" / "hand").rglob("*")
                                                 if p.is_file())


def test_interrupted_sessions_and_turns_are_listed_and_running_ones_told_apart(workspace, flywheel_process):
    killed = flywheel_process("collect", "--mode", "shared-autonomy", "--episodes", "2", "--into", "D_rig",
                              "--resolution", "32", "--renderer", "tiny", "--no-grid", cwd=workspace,
                              env={"FLYWHEEL_TEST_CRASH_AT": "session-after-episode-0"})
    assert killed.returncode == -9
    plan = IterationPlan(policy="pi@v1", recipe="uni-ahfe", training_data="D_rig@v1", training_data_id="0" * 64,
                         corrections="D_pi_corr", union="D_pi", episodes=30, collect_seed=50000, takeover_after=20.0,
                         benchmark="pick-place-seen", steps=10, batch_size=2, seed=0, learning_rate=None)
    turns = workspace / "policies" / ".iterations" / "pi"
    turns.mkdir(parents=True)
    turn = IterationState(turns / "from-v1.json", plan)
    turn.record("collect", {"version": "D_pi_corr@v1", "id": "1" * 64})
    by_kind = {item.kind: item for item in status(workspace).unfinished}
    assert by_kind["session"].state == "interrupted"
    finished = int(re.fullmatch(r"collection into D_rig: (\d+) finished episodes?", by_kind["session"].what)[1])
    assert finished >= 1 and by_kind["session"].finish == ("`flywheel datasets recover` (or the next collect or "
                                                           "iterate) registers them as a version of D_rig")
    assert by_kind["turn"].what == "flywheel iterate from pi@v1: next stage merge"
    assert (by_kind["turn"].state, by_kind["turn"].finish) == ("interrupted", "flywheel iterate pi@v1")
    fd = os.open(turns / "lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # as a live `flywheel iterate` holds it
    try:
        assert [u.state for u in status(workspace).unfinished if u.kind == "turn"] == ["running"]
    finally:
        os.close(fd)
    shown = flywheel_process("status", "--json", cwd=workspace)
    assert shown.returncode == 0 and len(json.loads(shown.stdout)["unfinished"]) == 2
    turn.record("merge", {})
    for stage in ("train", "evaluate", "report"):
        turn.record(stage, {})
    assert [u.kind for u in status(workspace).unfinished] == ["session"]  # a finished turn is not work
    with Store.open(workspace / "datasets") as store:  # a live session beside it is left to register its own
        live = SessionJournal.start(store, "live", into="D_live", lineage=Lineage(operation="collect"))
    recovered = flywheel_process("datasets", "recover", "--json", cwd=workspace)
    assert recovered.returncode == 0, recovered.stderr
    answer = json.loads(recovered.stdout)
    assert [(v["name"], v["version"], v["episodes"]) for v in answer["registered"]] == [("D_rig", "v1", finished)]
    assert answer["running"] == 1
    with Store.open(workspace / "datasets") as store:  # as status said: registered, with the episodes it counted
        assert store.resolve("D_rig@v1").summary.episodes == finished and store.catalog.versions("D_live") == []
    assert [u.state for u in status(workspace).unfinished] == ["running"]
    live.close()
    again = flywheel_process("datasets", "recover", cwd=workspace)
    assert again.returncode == 0 and again.stdout == "no interrupted session to register\n"
    assert status(workspace).unfinished == []


def test_a_running_evaluation_is_listed_and_a_dead_ones_mark_is_not(workspace):
    from flywheel.rig.evaluate import RUNNING, running_evaluation

    policies = workspace / "policies"
    (policies / RUNNING).mkdir(parents=True, exist_ok=True)
    (policies / RUNNING / "pi_old@v2#0123").touch()  # left by an evaluation whose process died
    with running_evaluation(policies, "pi_uni@v1"):
        (item,) = status(workspace).unfinished
        assert (item.kind, item.state, item.what) == ("evaluation", "running", "flywheel eval of pi_uni@v1")
        assert "flywheel policies rm pi_uni@v1" in item.finish and Path(item.path).parent == policies / RUNNING
    assert status(workspace).unfinished == []
    assert (policies / RUNNING / "pi_old@v2#0123").exists()  # status removes nothing


def test_decoded_frames_and_their_bound_are_shown(workspace, cli, monkeypatch):
    frames = workspace / "datasets" / ".flywheel" / "cache" / "frames" / "some_version"
    frames.mkdir(parents=True)
    (frames / "observation.images.wrist-64.npy").write_bytes(b"x" * 3000)
    (frames / ".observation.images.wrist-64.npy.0a1b.partial").write_bytes(b"x" * 500)  # a writer's, not counted
    assert status(workspace).frame_cache_bytes == 3000 and status(workspace).frame_cache_limit is None
    assert "frames    2.9 KiB decoded for training, no bound (cache.frames_limit)" in cli("status")[1]
    monkeypatch.setenv("FLYWHEEL_CACHE_FRAMES_LIMIT", "2GiB")
    code, out, _ = cli("status", "--json")
    assert code == 0 and json.loads(out)["frame_cache_limit"] == 2 ** 31
    assert "at most 2.0 GiB (cache.frames_limit)" in cli("status")[1]
