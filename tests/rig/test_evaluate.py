"""A trained VLA drives arm and hand in the rig in closed loop (`flywheel eval`)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from flywheel.errors import UsageError
from flywheel.rig.evaluate import EvalRequest, build_world, evaluate, run_trial
from flywheel.rig.objects import load_object_set
from flywheel.rig.scenes import make_scene
from flywheel.samples import quiet_native_stderr

pytestmark = pytest.mark.slow


def _request(root, **overrides) -> EvalRequest:
    return EvalRequest(**{"policy": "pi_uni", "policies": str(root), "trials": 2, "seed": 50, "renderer": "tiny",
                          "max_seconds": 1.0, **overrides})


def test_trials_are_reported_and_repeatable(trained):
    root, vla, _ = trained
    from flywheel.rig.evaluate import running_evaluations

    marked = []  # during each trial the evaluation is marked as running pi_uni@v1 (what `policies rm` asks)
    with quiet_native_stderr():
        first = evaluate(_request(root), on_trial=lambda _: marked.append(running_evaluations(root, "pi_uni@v1")))
        second = evaluate(_request(root))
    assert marked == [1, 1] and running_evaluations(root, "pi_uni@v1") == 0
    summary = first.summary()
    assert summary["policy"] == "pi_uni@v1" and summary["trials"] == 2 and summary["successes"] == 0
    assert [r["seed"] for r in summary["results"]] == [50, 51]
    results = summary["results"]
    assert summary["touched"] == sum(r["touched"] for r in results)
    assert summary["lifted"] == sum(r["lifted_m"] > 0.02 for r in results)
    assert summary["median_closest_m"] == pytest.approx(np.median([r["closest_m"] for r in results]))
    assert all(r["frames"] == 30 and r["reason"] == "the object is not in the box" and r["closest_m"] > 0
               for r in summary["results"])
    assert [(t.object, t.success, t.frames) for t in first.trials] == [(t.object, t.success, t.frames)
                                                                     for t in second.trials]
    json.dumps(summary)  # the report is plain JSON


class _Recorder:
    """A driver that plays a fixed action and keeps what it was shown."""

    label, cameras, resolution, instruction = "fixed", ("wrist",), 32, "pick"
    inputs = ["observation.state", "observation.images.wrist", "observation.tactile.force"]

    def __init__(self, action):
        self.action, self.seen = action, []

    def reset(self, seed):
        self.seen.clear()

    def act(self, frame):
        self.seen.append({key: np.array(frame[key]) for key in self.inputs})
        return self.action


def test_the_driver_sees_recorded_observations_and_moves_the_arm(rig_world):
    from flywheel.rig.world import ARM_HOME

    target = np.concatenate([np.asarray(ARM_HOME) + 0.2, np.zeros(12)])
    driver = _Recorder(target)
    scene = make_scene("random", load_object_set("seen"), 3)
    rig_world.reset(scene)
    at_start = np.linalg.norm(rig_world.object_pose(0)[0] - rig_world.tcp_pose()[:3, 3])
    outcome = run_trial(rig_world, driver, scene, script="pick-place", max_seconds=1.5)
    assert (outcome.success, outcome.frames, outcome.sim_seconds) == (False, 45, 1.5)
    assert 0 < outcome.closest_m <= at_start and not outcome.touched and abs(outcome.lifted_m) < 0.01
    assert driver.seen[0]["observation.images.wrist"].shape == (32, 32, 3)
    assert driver.seen[0]["observation.state"].shape == (18,) and driver.seen[0]["observation.tactile.force"].shape == (5, 3)
    assert np.abs(rig_world.arm_q() - target[:6]).max() < 0.02  # the policy's joint targets were followed

    with pytest.raises(UsageError, match="outputs 5 action values; this rig's arm and xhand hand take 18"):
        run_trial(rig_world, _Recorder(np.zeros(5)), scene, script="pick-place", max_seconds=0.1)


def test_bad_requests_fail_with_one_line(trained):
    root, _, lstm = trained
    with pytest.raises(UsageError, match=r"hand@v1 \(lstm recipe\) cannot drive the arm"):
        evaluate(_request(root, policy="hand"))
    with pytest.raises(UsageError, match="--mode handheld"):
        evaluate(_request(root, mode="handheld"))
    with pytest.raises(UsageError, match="--trials 0"):
        evaluate(_request(root, trials=0))
    with pytest.raises(UsageError, match="--seed -3: scene seeds are non-negative"):
        evaluate(_request(root, seed=-3))
    with pytest.raises(UsageError, match="--max-seconds 0: give a positive time limit"):
        evaluate(_request(root, max_seconds=0.0))
    with pytest.raises(UsageError, match="--set dim: not a setting of how pi_uni@v1 acts; choose from n_action_steps"):
        evaluate(_request(root, policy_options=(("dim", 8),)))
    with pytest.raises(UsageError, match="n_action_steps 99 exceeds chunk_size"):
        evaluate(_request(root, policy_options=(("n_action_steps", 99),)))
    for name, value in (("n_action_steps", 0), ("num_steps", 0), ("sample_average", 1.5)):  # were tracebacks
        with pytest.raises(UsageError, match=f"{name} {value} must be a whole number, at least 1"):
            evaluate(_request(root, policy_options=((name, value),)))
    with pytest.raises(UsageError, match="temporal_ensemble 'fast' must be a finite number"):
        evaluate(_request(root, policy_options=(("temporal_ensemble", "fast"),)))
    if not torch.cuda.is_available():
        with pytest.raises(UsageError, match="--device cuda: no CUDA device here; use --device cpu"):
            evaluate(_request(root, device="cuda"))


def test_inference_settings_change_how_the_policy_acts(trained):
    from flywheel.rig.policy_driver import load_driver

    root, _, _ = trained
    driver = load_driver(root, "pi_uni", instruction="pick", options={"sample_average": 3, "n_action_steps": 2})
    assert (driver.policy.config.sample_average, driver.policy.config.n_action_steps) == (3, 2)
    driver = load_driver(root, "pi_uni", instruction="pick", options={"temporal_ensemble": 0.01})
    assert driver.policy.config.temporal_ensemble == 0.01 and driver.policy._ensemble is not None
    with quiet_native_stderr():
        report = evaluate(_request(root, trials=1, policy_options=(("sample_average", 3),)))
    assert report.summary()["request"]["policy_options"] == (("sample_average", 3),)
    assert report.summary()["request"]["policy"] == report.policy == "pi_uni@v1"  # asked for as pi_uni
    assert report.trials[0].frames == 30


def test_loading_a_policy_to_act_leaves_no_file_in_the_temp_folder(trained, private_temp):
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.rig.policy_driver import check_inference_settings, load_driver

    root, _, _ = trained  # LeRobot's own config loading left one JSON file there per load
    check_inference_settings(PolicyRegistry(root).resolve("pi_uni"), {"n_action_steps": 2})
    load_driver(root, "pi_uni", instruction="pick")
    with quiet_native_stderr():
        evaluate(_request(root, trials=1))
    assert [path for path in private_temp.iterdir() if path.is_file()] == []


def test_eval_command_writes_a_report(trained, cli, workspace, tmp_path, monkeypatch):
    root, _, _ = trained
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(root))
    report = tmp_path / "eval.json"
    code, out, err = cli("eval", "pi_uni", "--trials", "1", "--max-seconds", "0.5", "--renderer", "tiny",
                       "--report", str(report), "--json", "--set", "sample_average=2")
    assert code == 0, err
    assert json.loads(out)["trials"] == 1 and json.loads(out)["request"]["policy_options"] == [["sample_average", 2]]
    assert json.loads(report.read_text())["results"][0]["frames"] == 15
    provenance = json.loads(report.read_text())["provenance"]  # what `flywheel report` links the policy back to
    assert provenance["recipe"] == "uni-ahfe" and provenance["datasets"] == trained[1].card["datasets"]
    code, out, _ = cli("report", str(report), str(report))
    assert code == 0 and provenance["datasets"][0]["ref"] in out and "+0 / -0" in out
    code, out, _ = cli("eval", "pi_uni", "--trials", "1", "--max-seconds", "0.5", "--renderer", "tiny")
    assert code == 0 and "/1 trials succeeded" in out and "touched the object in 0, lifted it in 0, median closest" in out
    code, _, err = cli("eval", "nope", "--trials", "1")
    assert code == 4 and "no policy named 'nope'" in err


def test_eval_of_a_policy_with_a_damaged_config_is_one_line(trained, cli, workspace, tmp_path, monkeypatch):
    import shutil

    root = tmp_path / "policies"
    shutil.copytree(trained[0], root)
    config = root / "pi_uni" / "v1" / "config.json"
    config.write_text(config.read_text()[:-40])  # cut short, as an interrupted copy leaves it
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(root))
    code, _, err = cli("eval", "pi_uni", "--trials", "1", "--max-seconds", "0.5", "--renderer", "tiny")
    assert code == 7 and f"{config}: not a readable policy config (" in err and "policies pull" in err
    assert len(err.strip().splitlines()) == 1


def test_an_interrupted_eval_says_what_ran_and_writes_no_report(trained, cli, workspace, tmp_path, monkeypatch):
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(trained[0]))
    import flywheel.rig.evaluate as evaluation

    real_trial, calls = evaluation._trial, []

    def ctrl_c_in_the_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # what Ctrl-C raises in the middle of a trial
        return real_trial(*args, **kwargs)

    monkeypatch.setattr(evaluation, "_trial", ctrl_c_in_the_second)
    report = tmp_path / "eval.json"
    code, _, err = cli("eval", "pi_uni", "--trials", "3", "--max-seconds", "0.5", "--renderer", "tiny",
                       "--report", str(report))
    assert code == 130 and not report.exists()
    assert re.search(r"  stopped after 1 of 3 trials, 0 succeeded; no report was written\nflywheel: interrupted\n$", err), err


def test_eval_refuses_a_report_it_could_not_write_before_any_trial(trained, cli, workspace, tmp_path, monkeypatch):
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(trained[0]))
    import flywheel.rig.evaluate as evaluation

    def no_trials(*args, **kwargs):
        raise AssertionError("trials ran although their report could not be written")

    monkeypatch.setattr(evaluation, "evaluate", no_trials)
    for target, message in ((tmp_path / "no" / "eval.json", "folder .*no does not exist; create it"),
                            (tmp_path, "is a folder; give a file name inside it")):
        code, _, err = cli("eval", "pi_uni", "--trials", "1", "--renderer", "tiny", "--report", str(target))
        assert code != 0 and re.search(rf"--report .*: {message}", err) and len(err.strip().splitlines()) == 1


def test_a_trial_starts_from_the_observation_a_session_recorded_for_that_seed(rig_session, rig_request):
    """What the policy sees at the start of trial seed s is what its training data shows for seed s."""
    import torch

    from flywheel.algebra.source import SourceVersion
    from flywheel.rig.episode import recorded_frame
    from flywheel.train.chunks import load_chunk_samples

    store, report = rig_session
    version = report.commit.version
    keys = ["observation.images.left", "observation.images.wrist", "observation.state", "observation.tactile.force"]
    samples = load_chunk_samples(SourceVersion(store, version), features=[*keys, "action"], image_size=32, chunk=2,
                                 episodes=[0], cache_root=store.layout.cache, cache_id=version.id)
    recorded = samples.batch(torch.tensor([0]))

    class Reader:
        label, cameras, resolution = "reader", ("left", "right", "wrist"), rig_request["resolution"]

    world = build_world(EvalRequest(policy="x", policies="unused", renderer="tiny"), Reader())
    try:
        world.reset(make_scene("random", load_object_set("seen"), rig_request["seed"]))
        code = np.zeros(1, dtype=np.int64)
        frame = recorded_frame(world, world.tcp_pose(), code, code, code, grip=0.0, grid=False)
    finally:
        world.close()
    assert np.array_equal(frame["observation.state"], recorded["observation.state"][0].numpy())
    assert np.array_equal(frame["observation.tactile.force"], recorded["observation.tactile.force"][0].numpy())
    for key in keys[:2]:
        seen = torch.from_numpy(frame[key]).permute(2, 0, 1).float() / 255
        assert (seen - recorded[key][0]).abs().mean() < 0.03  # the recorded frames went through AV1
