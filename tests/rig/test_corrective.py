"""Corrective sessions: a policy drives, the failure watch or a person hands over, the corrector recovers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.errors import UsageError
from flywheel.rig.features import CONTROL_SOURCES
from flywheel.rig.takeover import FailureWatch
from flywheel.samples import quiet_native_stderr

FRAME_S = 1 / 30


FAR_AHEAD = (100.0, 0.0, 0.3)  # an object the paths along +x keep coming closer to


def _watch_until_failure(watch: FailureWatch, path, *, target=FAR_AHEAD, lift=lambda t: 0.0,
                         touching=lambda t: False, seconds: float = 20.0):
    """(time, reason) of the first failure the watch reports along a tool path `path(t)`, or (None, None);
    the rule that fired is checked against the reason's wording."""
    watch.reset()
    for frame in range(int(seconds / FRAME_S)):
        t = frame * FRAME_S
        failure = watch.failure(t, tool=np.asarray(path(t), dtype=float), target=np.asarray(target, dtype=float),
                                lift_m=lift(t), touching=touching(t))
        if failure is not None:
            assert failure.reason.startswith(RULE_WORDING[failure.rule]), failure
            return t, failure.reason
    return None, None


RULE_WORDING = {"budget": "the policy did not finish", "stall": "the policy stalled",
                "no-progress": "the policy made no progress", "drop": "the policy dropped the object"}


def test_the_watch_hands_over_at_the_budget_when_the_policy_keeps_moving():
    t, reason = _watch_until_failure(FailureWatch(budget_s=4.0), lambda t: (0.05 * t, 0.0, 0.3))
    assert t == pytest.approx(4.0, abs=FRAME_S) and reason == "the policy did not finish in 4 s"


def test_the_watch_hands_over_when_the_tool_stalls_after_the_grace_period():
    # still from the start: the first second is grace, then 2.5 s without moving a centimetre
    t, reason = _watch_until_failure(FailureWatch(), lambda t: (0.0, 0.0, 0.3))
    assert t == pytest.approx(3.5, abs=FRAME_S) and reason.startswith("the policy stalled")
    # 5 cm/s for 2 s, then still: stalled once the last centimetre (from 1.8 s on) is 2.5 s behind
    t, _ = _watch_until_failure(FailureWatch(), lambda t: (0.05 * min(t, 2.0), 0.0, 0.3))
    assert t == pytest.approx(4.3, abs=FRAME_S)
    # trembling by a few millimetres is not progress
    t, reason = _watch_until_failure(FailureWatch(), lambda t: (0.004 * np.sin(7 * t), 0.0, 0.3))
    assert t == pytest.approx(3.5, abs=FRAME_S) and reason.startswith("the policy stalled")


def test_the_watch_hands_over_when_the_object_is_dropped_but_not_while_it_is_held_still():
    lifted_then_dropped = lambda t: 0.06 if 1.0 <= t < 2.0 else 0.0  # noqa: E731
    t, reason = _watch_until_failure(FailureWatch(), lambda t: (0.05 * t, 0.0, 0.3), lift=lifted_then_dropped)
    assert t == pytest.approx(2.0, abs=FRAME_S) and reason == "the policy dropped the object at 2.0 s"
    # lifted and held still (e.g. waiting above the box) is not a stall; the budget still applies
    t, reason = _watch_until_failure(FailureWatch(budget_s=6.0), lambda t: (0.0, 0.0, 0.3), lift=lambda t: 0.06)
    assert t == pytest.approx(6.0, abs=FRAME_S) and "did not finish" in reason
    # set down while the hand still touches it: not dropped
    t, reason = _watch_until_failure(FailureWatch(budget_s=3.0), lambda t: (0.05 * t, 0.0, 0.3),
                                     lift=lifted_then_dropped, touching=lambda t: True)
    assert "did not finish" in reason


def test_the_watch_hands_over_when_the_tool_gets_no_closer_to_the_object():
    # 10 cm/s straight at an object 36 cm away, then hovering 3 cm short of it without lifting it
    start, goal = np.array([0.0, 0.0, 0.3]), np.array([0.3, 0.0, 0.1])
    heading = (goal - start) / np.linalg.norm(goal - start)
    arrive_s = (np.linalg.norm(goal - start) - 0.03) / 0.1
    path = lambda t: start + heading * 0.1 * min(t, arrive_s)  # noqa: E731
    hovering = lambda t: path(t) + (0.0, 0.0, 0.02 * np.sin(3 * t))  # bobbing: not a stall  # noqa: E731
    t, reason = _watch_until_failure(FailureWatch(), hovering, target=goal)
    assert reason.startswith("the policy made no progress: the tool came less than 2 cm closer")
    # the last 2 cm of the approach were done 0.2 s before arriving; 5 s after that, none since
    assert t == pytest.approx(arrive_s - 0.2 + 5.0, abs=0.1)
    # circling the object at a constant distance: moving, but no closer
    circling = lambda t: goal + 0.2 * np.array([np.cos(t), np.sin(t), 0.0])  # noqa: E731
    t, reason = _watch_until_failure(FailureWatch(), circling, target=goal)
    assert t == pytest.approx(6.0, abs=FRAME_S) and reason.startswith("the policy made no progress")
    # the same hover while the object is lifted is carrying it, not failing
    t, reason = _watch_until_failure(FailureWatch(budget_s=12.0), hovering, target=goal, lift=lambda t: 0.05)
    assert "did not finish" in reason


@given(speed=st.floats(0.006, 0.5), budget=st.floats(1.0, 10.0), heading=st.floats(0, 2 * np.pi))
def test_a_tool_that_keeps_heading_for_the_object_is_left_to_the_budget(speed, budget, heading):
    direction = np.array([np.cos(heading), np.sin(heading), 0.0])
    t, reason = _watch_until_failure(FailureWatch(budget_s=budget), lambda t: direction * speed * t,
                                     target=direction * 1000.0, seconds=budget + 1)
    assert reason == f"the policy did not finish in {budget:g} s" and t == pytest.approx(budget, abs=FRAME_S)


@pytest.mark.parametrize("budget", [0.0, -1.0, float("nan"), float("inf")])
def test_a_budget_must_be_a_positive_time(budget):
    with pytest.raises(UsageError, match="--takeover-after .*: give the policy a positive time"):
        FailureWatch(budget_s=budget)


class _FixedPolicy:
    """A driver that sends the arm to a fixed pose off the object and keeps it there (a stalled policy)."""

    label, cameras, resolution, instruction = "fixed@v1", ("wrist",), 32, "pick"
    inputs = ["observation.state"]

    def __init__(self):
        from flywheel.rig.world import ARM_HOME

        self.action = np.concatenate([np.asarray(ARM_HOME) + 0.3, np.zeros(12)])
        self.calls = 0

    def reset(self, seed):
        self.calls = 0

    def act(self, frame):
        self.calls += 1
        return self.action


class _Frames:
    """An episode writer that keeps the recorded control columns and actions."""

    def __init__(self):
        self.rows = []

    def add(self, frame, where=""):
        self.rows.append({key: np.array(frame[key]) for key in ("intervention", "control.arm", "control.hand", "action")})

    def column(self, key):
        return np.array([row[key][0] for row in self.rows])


def _setup(rig_world, operator, writer):
    from flywheel.rig.copilots import make_copilot
    from flywheel.rig.episode import EpisodeSetup
    from flywheel.rig.ik import ArmIK
    from flywheel.rig.modes import mode

    ik = ArmIK(rig_world.config.ik_urdf(), dt=1.0 / 90, q=np.zeros(6))
    return EpisodeSetup(rig_world, mode("corrective"), operator, make_copilot("force"), ik, writer, max_seconds=12.0,
                        record_grid=False)


def _scene(seed):
    from flywheel.rig.objects import load_object_set
    from flywheel.rig.scenes import make_scene

    return make_scene("random", load_object_set("seen"), seed)


@pytest.mark.slow
def test_a_stalled_policy_is_taken_over_and_every_frame_says_who_commanded(rig_world):
    from flywheel.rig.corrective import run_corrective_episode
    from flywheel.rig.operators import make_operator

    policy, frames = _FixedPolicy(), _Frames()
    with quiet_native_stderr():
        outcome = run_corrective_episode(_setup(rig_world, make_operator("scripted"), frames), _scene(2),
                                         driver=policy, watch=FailureWatch(), seed=2)
    at = outcome.takeover.frame
    assert outcome.takeover.rule == "stall" and at == round(3.5 * 30)
    assert policy.calls == at  # the policy acted on every frame it commanded, never after
    assert outcome.frames == len(frames.rows) and outcome.frame_ranges() == {
        "failure_frames": [0, at], "recovery_frames": [at, outcome.frames]}
    intervention, arm, hand = frames.column("intervention"), frames.column("control.arm"), frames.column("control.hand")
    assert set(intervention[:at]) == {0} and set(intervention[at:]) == {1}
    assert set(arm[:at]) == set(hand[:at]) == {CONTROL_SOURCES.index("policy")}
    assert set(arm[at:]) == {CONTROL_SOURCES.index("corrector")} and set(hand[at:]) == {CONTROL_SOURCES.index("copilot")}
    # the recorded action of the policy's frames is what it commanded
    assert all(np.allclose(row["action"], policy.action) for row in frames.rows[:at])
    assert outcome.reason.startswith("the policy stalled") and "; corrected: " in outcome.reason
    assert outcome.operator_active_s > 0


@pytest.mark.slow
def test_a_policy_that_finishes_alone_is_recorded_without_a_takeover(rig_world, monkeypatch):
    import flywheel.rig.corrective as corrective
    from flywheel.rig.episode import SETTLE_S
    from flywheel.rig.operators import make_operator

    # the judge (tested on its own) says the task is done from the first look on, as it would for a policy that
    # placed the object: the policy's branch is what is under test here
    monkeypatch.setattr(corrective, "judge", lambda world, script: (True, "placed in the box"))
    policy, frames = _FixedPolicy(), _Frames()
    with quiet_native_stderr():
        outcome = corrective.run_corrective_episode(_setup(rig_world, make_operator("scripted"), frames), _scene(1),
                                                    driver=policy, watch=FailureWatch(), seed=1)
    assert outcome.takeover is None and outcome.success and outcome.reason == "the policy alone: placed in the box"
    assert policy.calls == corrective.SUCCESS_CHECK_FRAMES  # judged done at the first check, then no more actions
    assert outcome.frames == len(frames.rows) == corrective.SUCCESS_CHECK_FRAMES + round(SETTLE_S * 30)
    assert set(frames.column("intervention")) == {0}
    assert set(frames.column("control.arm")) == {CONTROL_SOURCES.index("policy")}
    assert outcome.frame_ranges() == {"failure_frames": None, "recovery_frames": None}
    assert outcome.operator_active_s == 0.0


class _WatchingPerson:
    """An operator who watches the policy and engages the clutch at `at_s`, then holds the controller still."""

    name, human, intervenes = "person", True, True

    def __init__(self, at_s):
        self.at_s, self.started = at_s, 0

    def start(self, view, *, seed, task):
        self.started += 1

    def command(self, view):
        from flywheel.rig.operators import OperatorInput

        return OperatorInput(pose=np.eye(4), clutch=view.t >= self.at_s, grip=0.0, done=view.t >= self.at_s + 1.0)

    def close(self):
        return None


@pytest.mark.slow
def test_a_person_takes_over_by_engaging_the_clutch(rig_world):
    from flywheel.rig.corrective import run_corrective_episode

    person, frames = _WatchingPerson(at_s=1.0), _Frames()
    with quiet_native_stderr():
        outcome = run_corrective_episode(_setup(rig_world, person, frames), _scene(0), driver=_FixedPolicy(),
                                         watch=FailureWatch(), seed=0)
    assert outcome.takeover.reason == "the operator took over at 1.0 s" and outcome.takeover.frame == 30
    assert outcome.takeover.rule == "operator"
    assert person.started == 1  # started once, at the episode's start, and watched from then on
    assert set(frames.column("intervention")[30:]) == {1} and not outcome.success


def test_the_free_hand_has_no_policy_to_correct():
    from flywheel.rig.corrective import run_corrective_episode
    from flywheel.rig.episode import EpisodeSetup
    from flywheel.rig.modes import mode

    class FloatingWorld:
        class config:
            floating_hand = True

    setup = EpisodeSetup(FloatingWorld(), mode("corrective"), None, None, None, None)
    with pytest.raises(UsageError, match="corrective sessions drive the arm"):
        run_corrective_episode(setup, None, driver=None, watch=FailureWatch(), seed=0)


@pytest.mark.slow
def test_a_corrective_session_records_both_parts_and_pins_the_policy(store, rig_request, trained):
    import pandas as pd

    from flywheel.algebra.episode_view import episode_view
    from flywheel.rig.session import CollectRequest, collect
    from flywheel.tables import read_parquet

    root, vla, _ = trained
    request = CollectRequest(**{**rig_request, "mode": "corrective", "episodes": 2, "into": "D_corr",
                                "resolution": None, "record_grid": False, "policies": str(root),
                                "policy": "pi_uni", "takeover_after": 2.0, "max_seconds": 12.0})
    with quiet_native_stderr():
        report = collect(store, request)
    version = report.commit.version
    assert version.lineage.params["policy"] == vla.label == "pi_uni@v1"  # the exact version, not the name
    summary = report.summary()["corrective"]
    assert summary["taken_over"] == 2  # four training steps cannot place an object within two seconds
    assert summary["corrected_successes"] == sum(e.success for e in report.episodes if e.takeover)
    assert summary["takeovers"] == {"budget": 2}
    table = pd.concat([read_parquet(path) for path in sorted((store.path(version) / "data").rglob("*.parquet"))])
    for record in store.catalog.episodes(version.key):
        meta = record.metadata
        assert meta["policy"] == "pi_uni@v1" and meta["resolution"] == rig_request["resolution"]  # the policy's
        rows = table[table["episode_index"] == record.index]
        flags = rows["intervention"].to_numpy()
        assert len(flags) == record.length
        spans = episode_view(store, "D_corr", episode=record.index).interventions  # what `episodes show` reports
        if meta["mode"] == "policy":
            assert meta["takeover"] is None and set(flags) == {0} and spans == []
            continue
        assert meta["mode"] == "corrective" and meta["takeover"] == "the policy did not finish in 2 s"
        assert meta["takeover_rule"] == "budget"
        start, end = meta["recovery_frames"]
        assert meta["failure_frames"] == [0, start] and end == record.length
        assert set(flags[:start]) == {0} and set(flags[start:]) == {1}
        assert spans == [(start, end)]
    # D^(k) = D_success ∪ D_corrective: the policy's successes and the corrected episodes, by metadata
    kept = [r.index for r in store.catalog.episodes(version.key)
            if r.metadata["mode"] == "corrective" or r.metadata["success"]]
    assert len(kept) >= summary["taken_over"]
    assert json.loads(json.dumps(report.summary()))["version"] == "D_corr@v1"  # plain JSON, as the CLI prints it


def test_corrective_requests_are_checked_before_anything_runs(store, rig_request, trained, tmp_path):
    import shutil

    from flywheel.errors import IntegrityError
    from flywheel.rig.session import CollectRequest, collect

    root, _, _ = trained
    base = {**rig_request, "mode": "corrective", "episodes": 1, "into": "D_corr", "policies": str(root),
            "resolution": None}
    cases = [
        ({"policy": None}, "--mode corrective needs the policy to correct: add --policy"),
        ({"policy": "hand"}, r"hand@v1 \(lstm recipe\) cannot drive the arm"),
        ({"policy": "pi_uni", "resolution": 64}, "--resolution 64: policy pi_uni@v1 reads 32 px images"),
        ({"policy": "pi_uni", "cameras": ("left",)}, "reads camera 'right', which this session does not record"),
        ({"policy": "pi_uni", "takeover_after": 0.0}, "--takeover-after 0: give the policy a positive time"),
        ({"policy": "nope"}, "no policy named 'nope'"),
        ({"mode": "shared-autonomy", "policy": "pi_uni"}, "--policy pi_uni: only --mode corrective runs a policy"),
    ]
    for change, message in cases:
        with pytest.raises(Exception, match=message):
            collect(store, CollectRequest(**{**base, **change}))
    damaged = tmp_path / "damaged"
    shutil.copytree(root, damaged)
    (damaged / "pi_uni" / "v1" / "config.json").write_text("[]")  # was a traceback
    with pytest.raises(IntegrityError, match=r"v1/config.json: not a readable policy config \(an array, not a JSON object"):
        collect(store, CollectRequest(**{**base, "policy": "pi_uni", "policies": str(damaged)}))
    assert store.catalog.latest("D_corr") is None


def test_the_collect_command_refuses_corrective_without_a_policy(cli, workspace):
    code, _, err = cli("collect", "--mode", "corrective", "--episodes", "1", "--into", "D_corr")
    assert code != 0 and "--mode corrective needs the policy to correct" in err and len(err.strip().splitlines()) == 1
