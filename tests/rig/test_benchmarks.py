"""Named evaluation benchmarks: the shipped specs, their checks, and `flywheel eval --benchmark`."""

import json

import pytest

from flywheel.errors import UsageError
from flywheel.rig.benchmarks import benchmarks, load_benchmark
from flywheel.rig.objects import load_object_set
from flywheel.rig.scenes import SCENES, make_scene


def test_every_shipped_benchmark_names_real_objects_and_scenes():
    found = {b.name: b for b in benchmarks()}
    assert {"pick-place-seen", "pick-place-unseen", "grid-upright-inverted", "corner"} <= set(found)
    for benchmark in found.values():
        assert load_object_set(benchmark.objects).objects and benchmark.scene in SCENES and benchmark.trials >= 1
    assert found["pick-place-seen"].settings() == {  # what `flywheel eval` does without flags, so old reports compare
        "trials": 30, "seed": 10000, "mode": "shared-autonomy", "objects": "seen", "scene": "random",
        "embodiment": "xhand", "occluded": (), "max_seconds": 20.0}


def test_the_grid_benchmark_visits_every_cell_upright_and_inverted_once():
    grid = load_benchmark("grid-upright-inverted")
    objects = load_object_set(grid.objects)
    visits = [make_scene(grid.scene, objects, seed) for seed in range(grid.seed, grid.seed + grid.trials)]
    assert sorted((scene.cell, scene.placements[0].inverted) for scene in visits) == \
        [(cell, inverted) for cell in range(9) for inverted in (False, True)]


@pytest.mark.parametrize(("text", "message"), [
    ('description = "x"\ntrials = 3\nseed = 1\nobject = "seen"\n', "unknown setting 'object'"),
    ('description = "x"\nseed = 1\n', "no 'trials'"),
    ('description = "x"\ntrials = 0\nseed = 1\n', "trials = 0; a benchmark runs at least one trial"),
    ('description = "x"\ntrials = "ten"\nseed = 1\n', "trials = 'ten'; it must be a whole number"),
    ('description = "x"\ntrials = 3\nseed = -5\n', "seed = -5; scene seeds are non-negative integers"),
    ('description = "x"\ntrials = 3\nseed = 1\nmode = "handheld"\n', "mode = 'handheld'; choose one of"),
    ('description = "x"\ntrials = 3\nseed = 1\noccluded = "right"\n', "it must be a list of camera names"),
    ("trials = [", "not a readable TOML benchmark"),
])
def test_a_bad_benchmark_file_is_named_with_its_setting(tmp_path, text, message):
    path = tmp_path / "mine.toml"
    path.write_text(text)
    with pytest.raises(UsageError, match=f"{path}: .*{message}" if "TOML" not in message else message):
        load_benchmark(str(path))
    with pytest.raises(UsageError, match="known benchmarks: corner, .*pick-place-seen"):
        load_benchmark("pick-place-everything")


def test_eval_on_a_benchmark_records_it_and_refuses_to_change_it(trained, cli, workspace, tmp_path, monkeypatch):
    root, _, _ = trained
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(root))
    spec = tmp_path / "smoke.toml"
    spec.write_text('description = "one short trial"\ntrials = 1\nseed = 9000\nscene = "grid"\nmax_seconds = 0.5\n')
    report = tmp_path / "eval.json"
    code, out, err = cli("eval", "pi_uni", "--benchmark", str(spec), "--renderer", "tiny", "--report", str(report))
    assert code == 0, err
    assert "benchmark smoke: shared-autonomy, seen objects, seeds 9000..9000" in out
    request = json.loads(report.read_text())["request"]
    assert (request["benchmark"], request["trials"], request["scene"], request["seed"]) == ("smoke", 1, "grid", 9000)
    code, out, _ = cli("report", str(report))
    assert code == 0 and "benchmark: smoke (shared-autonomy, seen objects, grid scene" in out
    code, _, err = cli("eval", "pi_uni", "--benchmark", str(spec), "--seed", "1")
    assert code == 2 and err.count("\n") == 1 and "--seed with --benchmark" in err
    code, out, _ = cli("benchmarks", "--json")
    assert code == 0 and {"name": "corner"}.items() <= next(b for b in json.loads(out) if b["name"] == "corner").items()
