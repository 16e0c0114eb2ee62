"""The dataset-algebra commands: thin layers that print what they created and fail with one line."""

import json

from flywheel.cli.main import EXIT_CODES
from flywheel.errors import ConflictError, UsageError


def test_algebra_commands_end_to_end(cli, workspace, sample_source, other_source):
    assert cli("datasets", "add", "D_a", str(sample_source))[0] == 0
    assert cli("datasets", "add", "D_b", str(other_source))[0] == 0
    code, out, _ = cli("merge", "D_a", "D_b", "D_a", "--into", "D_ab", "--json")
    merged = json.loads(out)
    assert code == 0 and merged["episodes"] == 5 and len(merged["skipped_duplicates"]) == 2
    assert merged["operation"]["name"] == "merge" and [p["ref"] for p in merged["parents"]] == ["D_a@v1", "D_b@v1"]
    code, out, _ = cli("episodes", "set", "D_ab", "--episode", "0", "--episode", "3", "success=true", "operator=ana")
    assert code == 0 and "D_ab@v2" in out
    code, out, _ = cli("episodes", "D_ab", "--where", "success == true", "--json")
    assert [e["episode_index"] for e in json.loads(out)] == [0, 3]
    assert "OPERATOR" in cli("episodes", "D_ab")[1]
    code, out, _ = cli("episodes", "D_ab", "--fields", "operator,length")
    assert code == 0 and out.splitlines()[0].split() == ["EPISODE", "OPERATOR", "LENGTH"]
    code, out, _ = cli("episodes", "D_ab", "--where", "length / 2 > 100", "--fields", "length")
    assert code == 0 and out == "no episode of D_ab@v2 matches --where 'length / 2 > 100'\n"
    code, out, _ = cli("episodes", "D_ab", "--where", "length - 2 * 4 == 2", "--json")  # D_a's two, 10 frames each
    assert [e["episode_index"] for e in json.loads(out)] == [0, 1]
    code, out, _ = cli("episodes", "D_ab", "--by", "operator")
    assert code == 0 and [line.split() for line in out.splitlines()[1:3]] == [["-", "3", "26", "0", "0", "3"],
                                                                             ["ana", "2", "18", "2", "0", "0"]]
    assert out.splitlines()[-1].split() == ["total", "5", "44", "2", "0", "3"]
    code, _, err = cli("episodes", "D_ab", "--by", "weight")
    assert code == EXIT_CODES[UsageError] and err.count("\n") == 1 and "unknown field 'weight'" in err
    code, out, _ = cli("filter", "D_ab", "--where", "operator == 'ana'", "--into", "D_ana")
    assert code == 0 and "created D_ana@v1" in out and "2 episodes" in out
    code, out, _ = cli("split", "D_ab", "--into", "D_tr=0.6", "--into", "D_va=0.4", "--seed", "1", "--json")
    assert [p["episodes"] for p in json.loads(out)] == [3, 2]
    code, out, _ = cli("trim", "D_ab", "--episode", "1", "--frames", "2:6", "--into", "D_cut", "--json")
    assert json.loads(out)["frames"] == 44 - 10 + 4
    cli("episodes", "set", "D_cut", "--episode", "2", "recovery_frames=[3,7]")
    code, out, _ = cli("trim", "D_cut", "--to", "recovery_frames", "--into", "D_rec", "--json")
    assert code == 0 and json.loads(out)["frames"] == 38 - 8 + 4  # episode 2 (8 frames) cut to 4
    code, out, _ = cli("resample", "D_a", "--fps", "10", "--into", "D_10", "--json")
    assert json.loads(out)["fps"] == 10
    code, out, _ = cli("resample", "D_a", "--fps", "20", "--interpolate", "--into", "D_20", "--json")
    assert code == 0 and (json.loads(out)["fps"], json.loads(out)["frames"]) == (20, 14)
    code, out, _ = cli("diff", "D_a", "D_ab", "--json")
    assert json.loads(out)["added"] == [2, 3, 4]
    assert "3 added" in cli("diff", "D_a", "D_ab")[1]
    shown = cli("diff", "D_a", "D_a")[1]  # nothing moved: one line names the unchanged features
    assert "stats unchanged: " in shown and "observation.state" in shown and "stats observation.state" not in shown



def test_episodes_unset_and_an_edit_that_changes_nothing(cli, workspace, other_source):
    assert cli("datasets", "add", "D_b", str(other_source))[0] == 0
    assert cli("episodes", "set", "D_b", "--episode", "1", "operator=ana")[0] == 0
    code, out, _ = cli("episodes", "set", "D_b", "--episode", "0", "--episode", "2", "reviwer=bo", "note=x")
    assert code == 0 and out.startswith("created D_b@v3 (")
    code, out, _ = cli("episodes", "unset", "D_b", "--where", "reviwer == 'bo'", "reviwer", "--json")
    assert code == 0 and json.loads(out)["new_version"] and json.loads(out)["version"] == "v4"
    assert "REVIWER" not in cli("episodes", "D_b")[1] and "NOTE" in cli("episodes", "D_b")[1]
    code, _, err = cli("episodes", "unset", "D_b", "--episode", "0", "reviwer")
    assert code == EXIT_CODES[UsageError] and err.count("\n") == 1 and "no chosen episode has it" in err
    code, out, _ = cli("episodes", "unset", "D_b", "--episode", "0", "--episode", "2", "note")  # back to v2's content
    assert code == 0 and out.splitlines() == [
        out.splitlines()[0], "  note: D_b still names D_b@v4, its latest; give D_b@v2 (or tag it) to use this content"]
    assert out.startswith("unchanged, identical to D_b@v2 (")  # it said "created D_b@v2" when nothing was
    code, out, _ = cli("episodes", "set", "D_b", "--episode", "0", "note=x", "--json")
    assert (json.loads(out)["new_version"], json.loads(out)["version"], json.loads(out)["latest_of_name"]) == (
        False, "v4", "D_b@v4")  # episode 0 already holds it: the latest itself


def test_algebra_errors_are_one_line_and_create_nothing(cli, workspace, sample_source, tmp_path):
    from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr

    with quiet_native_stderr():
        slow = create_sample_dataset(tmp_path / "slow", SampleSpec(episodes=1, frames_per_episode=4, fps=10))
    cli("datasets", "add", "D_a", str(sample_source))
    cli("datasets", "add", "D_slow", str(slow))
    cases = [
        (["merge", "D_a", "D_slow", "--into", "D_x"], ConflictError, "fps 30 vs 10"),
        (["filter", "D_a", "--where", "length >", "--into", "D_x"], UsageError, "expected"),
        (["filter", "D_a", "--where", "colour == 1", "--into", "D_x"], UsageError, "known fields:"),
        (["trim", "D_a", "--episode", "0", "--frames", "9:3", "--into", "D_x"], UsageError, "leaves no frames"),
        (["trim", "D_a", "--to", "recovery_frames", "--into", "D_x"], UsageError, "no episode of D_a has recovery"),
        (["trim", "D_a", "--to", "outcome", "--into", "D_x"], UsageError, "trim to a frame-range field"),
        (["trim", "D_a", "--to", "recovery_frames", "--episode", "0", "--into", "D_x"], UsageError, "without --episode"),
        (["trim", "D_a", "--into", "D_x"], UsageError, "or --to FIELD"),
        (["resample", "D_a", "--fps", "7", "--into", "D_x"], UsageError, "does not divide 30"),
        (["resample", "D_a", "--fps", "12.5", "--interpolate", "--into", "D_x"], UsageError, "whole number"),
        (["split", "D_a", "--into", "D_x=2"], UsageError, "(0, 1]"),
        (["episodes", "set", "D_a", "--episode", "0", "length=3"], UsageError, "cannot be set"),
    ]
    for args, error, fragment in cases:
        code, _, err = cli(*args)
        assert code == EXIT_CODES[error], args
        assert fragment in err and err.count("\n") == 1, (args, err)
    assert json.loads(cli("datasets", "list", "--json")[1])[0]["name"] == "D_a"
    assert "D_x" not in cli("datasets", "list")[1]


def test_a_derived_version_with_another_schema_than_its_name_held_is_pointed_out(cli, workspace, sample_source,
                                                                               image_sources):
    assert cli("datasets", "add", "D_a", str(sample_source))[0] == 0
    assert cli("datasets", "add", "D_img", str(image_sources[0]))[0] == 0  # its camera is stored as images
    code, out, _ = cli("filter", "D_a", "--where", "true", "--into", "D_img")  # a slip of --into
    assert code == 0 and out.splitlines()[1] == ("  note: its schema is not D_img@v1's: feature "
                                                 "observation.images.wrist: image (32, 32, 3) -> video (32, 32, 3) "
                                                 "(`flywheel diff D_img@v1 D_img@v2`)"), out
    code, out, _ = cli("filter", "D_a", "--where", "length > 0", "--into", "D_b", "--json")
    assert code == 0 and json.loads(out)["schema_changes"] == []  # a new name: nothing to compare with
    code, out, _ = cli("trim", "D_img", "--episode", "0", "--frames", "1:5", "--into", "D_img", "--json")
    assert code == 0 and json.loads(out)["schema_changes"] == []  # same schema as D_img@v2
