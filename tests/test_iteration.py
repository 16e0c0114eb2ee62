"""`flywheel iterate`: a whole turn of the loop in the rig, its record, resuming after kill -9, and refusals."""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

import pytest

from flywheel.errors import ConflictError, NotFoundError, UsageError
from flywheel.iteration import STAGES, IterationRequest, iteration_folder, iterate, keep_error
from flywheel.policies.registry import PolicyRegistry
from flywheel.samples import quiet_native_stderr
from flywheel.store.store import Store

TINY = dict(episodes=1, takeover_after=1.0, renderer="tiny")


def turn(workspace: Path, policy: str, **given):
    with Store.open(workspace / "datasets") as store, quiet_native_stderr():
        return iterate(store, PolicyRegistry(workspace / "policies"),
                       IterationRequest(policy=policy, **{"benchmark": str(workspace / "short.toml"), **TINY, **given}))


def preview_turn(workspace: Path, policy: str, **given):
    from flywheel.iteration import preview

    with Store.open(workspace / "datasets") as store:
        return preview(store, PolicyRegistry(workspace / "policies"),
                       IterationRequest(policy=policy, **{"benchmark": str(workspace / "short.toml"), **TINY, **given}))


def test_a_turn_retrains_from_a_fresh_start_on_the_union_and_compares_both_iterations(turn_workspace):
    ws = turn_workspace
    registry = PolicyRegistry(ws / "policies")
    first = registry.resolve("pi_uni@v1")
    planned = preview_turn(ws, "pi_uni", union="D_next")  # --dry-run: the plan, nothing written
    assert planned.plan.policy == "pi_uni@v1" and planned.done == {} and not planned.state_path.exists()
    result = turn(ws, "pi_uni", union="D_next")
    assert result.plan == planned.plan
    done = result.done
    assert result.plan.policy == "pi_uni@v1" and result.resumed == () and set(done) == set(STAGES)
    with Store.open(ws / "datasets") as store:
        session = store.resolve(done["collect"]["version"])
        assert session.lineage.params["mode"] == "corrective" and session.lineage.params["policy"] == "pi_uni@v1"
        union = store.resolve(done["merge"]["version"])
        assert [p.id for p in union.parents] == [first.card["datasets"][0]["id"], session.id]
        assert union.summary.episodes == 2 + 1
    second = registry.resolve(done["train"]["policy"])
    assert second.label == "pi_uni@v2" and second.card["datasets"] == [{"ref": str(union.key), "id": union.id}]
    for key in ("recipe", "steps", "batch_size", "seed", "options", "learning_rate"):
        assert second.card[key] == first.card[key], key
    assert second.card["init"] == "fresh" and second.card["resumed"] is False
    reports = {label: json.loads(Path(path).read_text()) for label, path in done["evaluate"]["reports"].items()}
    assert [r["policy"] for r in reports.values()] == ["pi_uni@v1", "pi_uni@v2"]
    assert [r["successes"] for r in reports.values()] == done["report"]["successes"]
    assert all([t["seed"] for t in r["results"]] == [10000, 10001] for r in reports.values())
    assert "pi_uni@v2" in Path(done["report"]["markdown"]).read_text()

    again = turn(ws, "pi_uni@v1")  # a recorded turn is read back, not run again
    assert again.resumed == STAGES and again.done == done and len(registry.versions("pi_uni")) == 2

    # the next turn starts from the newest iteration, keeps the first turn's session, names and benchmark,
    # and accumulates the data
    following = turn(ws, "pi_uni", benchmark=None, episodes=None, takeover_after=None)
    assert following.plan.policy == "pi_uni@v2" and following.plan.training_data == str(union.key)
    for key in ("benchmark", "episodes", "takeover_after", "union", "corrections"):
        assert getattr(following.plan, key) == getattr(result.plan, key), key
    assert following.plan.collect_seed == result.plan.collect_seed + 1000  # new scenes every turn
    assert following.done["evaluate"]["reports"]["pi_uni@v2"] == done["evaluate"]["reports"]["pi_uni@v2"]  # reused
    assert [label for label, _ in following.done["report"]["history"]] == ["pi_uni@v1", "pi_uni@v2", "pi_uni@v3"]
    assert following.done["report"]["reports"][:2] == list(done["evaluate"]["reports"].values())  # the whole loop
    with Store.open(ws / "datasets") as store:
        grown = store.resolve(following.done["merge"]["version"])
        assert str(grown.key) == "D_next@v2" and grown.parents[0].id == union.id
        assert grown.summary.episodes == union.summary.episodes + 1


def test_a_killed_turn_finishes_without_redoing_what_it_had_done(turn_workspace, flywheel_process):
    ws = turn_workspace
    command = ["iterate", "pi_uni", "--benchmark", "short.toml", "--episodes", "1", "--takeover-after", "1",
               "--renderer", "tiny", "--steps", "5", "--checkpoint-every", "2", "--json"]
    dry = flywheel_process(*command, "--dry-run", cwd=ws)
    assert dry.returncode == 0 and json.loads(dry.stdout)["dry_run"] is True, dry.stderr
    assert not (ws / "policies" / ".iterations").exists()  # a dry run writes nothing
    for point in ("iterate-collect-done", "train-step-3", "iterate-train-done"):
        killed = flywheel_process(*command, cwd=ws, env={"FLYWHEEL_TEST_CRASH_AT": point})
        assert killed.returncode == -9, (point, killed.stderr)
    finished = flywheel_process(*command, cwd=ws)
    assert finished.returncode == 0, finished.stderr
    done = json.loads(finished.stdout)
    assert done["collect"]["adopted"] is True and done["train"]["adopted"] is True
    assert done["already_done"] == ["collect", "merge"]
    with Store.open(ws / "datasets") as store:
        assert len(store.versions("D_pi_uni_corr")) == 1 and len(store.versions("D_pi_uni")) == 1
    registry = PolicyRegistry(ws / "policies")
    assert [v.label for v in registry.versions("pi_uni")] == ["pi_uni@v1", "pi_uni@v2"]
    assert registry.resolve("pi_uni@v2").card["resumed"] is True  # the killed run went on from its checkpoint
    assert not list((ws / "policies" / ".runs").iterdir())


def test_turns_are_refused_before_anything_runs(turn_workspace):
    ws = turn_workspace
    for given, error, message in (
            (dict(benchmark="no-such-benchmark"), UsageError, "benchmark 'no-such-benchmark'"),
            (dict(episodes=0), UsageError, "--episodes 0"),
            (dict(steps=0), UsageError, "--steps 0: must be at least 1"),
            # each of these failed only at its stage, after the corrective session had run
            (dict(options=(("image_size", 4),)), UsageError, "image_size 4 must be a whole number, at least 8 px"),
            (dict(eval_options=(("n_action_steps", 0),)), UsageError, "--eval-set .*n_action_steps 0 must be"),
            (dict(eval_options=(("dim", 8),)), UsageError, "--eval-set dim: not a setting of how pi_uni@v1 acts"),
            (dict(takeover_after=-1.0), UsageError, "--takeover-after -1: give the policy a positive time"),
            (dict(policy="hand"), UsageError, "hand@v1 is a 'lstm' policy; a turn runs an arm-hand policy"),
            (dict(policy="nobody"), NotFoundError, "no policy named 'nobody'")):
        with pytest.raises(error, match=message):
            turn(ws, given.pop("policy", "pi_uni"), **given)
    registry = PolicyRegistry(ws / "policies")
    card = registry.resolve("pi_uni@v1").path / "card.json"
    data = json.loads(card.read_text())
    card.write_text(json.dumps({**data, "datasets": [{"ref": "D_elsewhere@v1", "id": "ab" * 32}]}))
    with pytest.raises(NotFoundError, match=r"trained on D_elsewhere@v1 .*flywheel datasets pull D_elsewhere@v1"):
        turn(ws, "pi_uni")
    card.write_text(json.dumps(data))
    folder = iteration_folder(registry, "pi_uni")
    with Store.open(ws / "datasets") as store:
        assert store.catalog.versions("D_pi_uni_corr") == []  # nothing was collected by the refused turns
    assert list(folder.glob("from-v*.json")) == []  # nor a turn recorded
    fd = os.open(folder / "lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        with pytest.raises(ConflictError, match="another `flywheel iterate` is turning pi_uni"):
            turn(ws, "pi_uni")
    finally:
        os.close(fd)


def test_an_unfinished_turn_is_finished_first_and_only_with_its_settings(turn_workspace, monkeypatch):
    import flywheel.iteration_stages as stages

    ws = turn_workspace

    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setitem(stages.RUNNERS, "train", interrupted)
    with pytest.raises(KeyboardInterrupt):
        turn(ws, "pi_uni")
    monkeypatch.undo()
    with pytest.raises(ConflictError, match=r"has episodes = 1, not 2; run it with its settings \(or none\)"):
        turn(ws, "pi_uni", episodes=2)
    result = turn(ws, "pi_uni", episodes=None, takeover_after=None)  # what is not given agrees with the record
    assert result.resumed == ("collect", "merge") and result.done["train"]["policy"] == "pi_uni@v2"
    for done in ("pi_uni@v1", "pi_uni~1"):  # the turn trained pi_uni@v2, so pi_uni~1 is where it started
        with pytest.raises(ConflictError, match="it is done; add --restart"):
            turn(ws, done, episodes=2)


def test_a_turn_trains_with_the_set_values_of_its_policy_also_from_older_cards(turn_workspace):
    from flywheel.iteration import plan_iteration

    ws = turn_workspace
    registry = PolicyRegistry(ws / "policies")
    card_path = registry.resolve("pi_uni@v1").path / "card.json"
    card = json.loads(card_path.read_text())
    with Store.open(ws / "datasets") as store:
        request = IterationRequest(policy="pi_uni")
        assert card["options"] == [] and plan_iteration(store, registry, request).options == ()
        card_path.write_text(json.dumps({**card, "options": [["image_size", 32], ["num_steps", 4]]}))
        assert plan_iteration(store, registry, request).options == (("image_size", 32), ("num_steps", 4))
        older = {key: value for key, value in card.items() if key != "options"}  # cards before they recorded --set
        older["config"] = {**card["config"], "image_size": 64, "chunk_size": 32}
        card_path.write_text(json.dumps(older))
        assert plan_iteration(store, registry, request).options == (("chunk_size", 32), ("image_size", 64))
        given = IterationRequest(policy="pi_uni", options=(("image_size", 32),))
        assert plan_iteration(store, registry, given).options == (("image_size", 32),)


def test_a_turn_unions_the_session_with_its_training_data_on_the_features_both_hold(turn_workspace):
    """A policy trained on data without a feature the rig records: the union leaves it out of the session."""
    from flywheel.algebra.select import select_features
    from flywheel.train.run import TrainSettings, train

    ws = turn_workspace
    registry = PolicyRegistry(ws / "policies")
    with Store.open(ws / "datasets") as store:
        data = registry.resolve("pi_uni@v1").card["datasets"][0]["ref"]
        select_features(store, data, drop=["control.hand"], into="D_less")
        train(store, registry, "uni-ahfe", ["D_less"], into="pi_less", settings=TrainSettings(steps=2, batch_size=4))
    result = turn(ws, "pi_less", union="D_less_next")
    merged = result.done["merge"]
    (session_version,) = [result.done["collect"]["version"]]
    assert merged["dropped_features"] == {session_version: ["control.hand"]}
    with Store.open(ws / "datasets") as store:
        union = store.resolve(merged["version"])
        assert "control.hand" not in union.summary.features and union.summary.episodes == 2 + 1
    assert registry.resolve(result.done["train"]["policy"]).card["datasets"][0]["id"] == union.id


@pytest.mark.parametrize("keep, said", [
    ("", '--keep: empty expression; e.g. --keep "success == true and length > 30"'),
    ("success ==", "--keep 'success ==': expected a field, a literal or '(' at the end"),
])
def test_keep_errors_name_the_keep_flag_in_their_examples_too(keep, said):
    from flywheel.algebra.expr import parse

    with pytest.raises(UsageError) as raised:
        parse(keep)
    assert str(keep_error(raised.value)) == said
    other = UsageError("D@v9: no such version")
    assert keep_error(other) is other


def test_a_turn_unions_only_the_session_episodes_its_keep_expression_holds_for(turn_workspace, cli):
    ws = turn_workspace
    with pytest.raises(UsageError, match=r"--keep 'success ==': expected a field, a literal or '\(' at the end"):
        turn(ws, "pi_uni", keep="success ==")
    with Store.open(ws / "datasets") as store:
        assert store.catalog.versions("D_pi_uni_corr") == []  # refused before the session
    # the fields are the session's, known once it is recorded: it stays, and a --restart goes on from it
    for keep, message in (("sucess == true", r"unknown field 'sucess' \(did you mean 'success'\?\)"),
                          ("session_episode == 9", "matches no episode of D_pi_uni_corr@v1")):
        with pytest.raises(UsageError, match=rf"--keep '{keep}':? {message}.*; the session stays as D_pi_uni_corr@v1: "
                                             r"give another --keep with --restart"):
            turn(ws, "pi_uni", episodes=2, keep=keep, restart=True)
    result = turn(ws, "pi_uni", episodes=2, keep="session_episode == 1", restart=True)
    assert result.done["collect"] == {"version": "D_pi_uni_corr@v1", "id": result.done["collect"]["id"],
                                      "adopted": True}
    merged = result.done["merge"]
    assert merged["kept"] == "D_pi_uni_corr_kept@v1" and merged["kept_episodes"] == 1
    with Store.open(ws / "datasets") as store:
        session, kept = store.resolve("D_pi_uni_corr@v1"), store.resolve(merged["kept"])
        assert [r.metadata["session_episode"] for r in store.catalog.episodes(kept.key)] == [1]
        assert [p.id for p in kept.parents] == [session.id] and kept.lineage.params["where"] == "session_episode == 1"
        union = store.resolve(merged["version"])
        assert union.summary.episodes == 2 + 1 and union.parents[1].id == kept.id
    from flywheel.iteration import describe_stage

    assert "∪ the session where session_episode == 1 (as D_pi_uni_corr_kept)" in describe_stage("merge", result.plan)
    following = preview_turn(ws, "pi_uni")  # the next turn keeps what this one kept, unless told otherwise
    assert following.plan.policy == "pi_uni@v2" and following.plan.keep == "session_episode == 1"
    code, _, err = cli("--workspace", str(ws), "iterate", "pi_uni", "--keep", "success ==", "--dry-run")
    assert code != 0 and "--keep 'success ==': expected" in err and len(err.strip().splitlines()) == 1
    code, out, _ = cli("--workspace", str(ws), "iterate", "pi_uni", "--dry-run")
    assert code == 0 and "the session where session_episode == 1 (as D_pi_uni_corr_kept)" in out
    assert preview_turn(ws, "pi_uni", keep_all=True).plan.keep is None  # --no-keep: the whole session again
    with pytest.raises(UsageError, match="--keep 'success == true' and --no-keep: give one of them"):
        preview_turn(ws, "pi_uni", keep="success == true", keep_all=True)
    code, out, _ = cli("--workspace", str(ws), "iterate", "pi_uni", "--no-keep", "--dry-run")
    assert code == 0 and "∪ the session into" in out and "where" not in out.split("∪ the session")[1].split("\n")[0]
    with pytest.raises(SystemExit) as refused:  # argparse's own refusal, as for any two flags that exclude each other
        cli("--workspace", str(ws), "iterate", "pi_uni", "--no-keep", "--keep", "success", "--dry-run")
    assert refused.value.code == 2
