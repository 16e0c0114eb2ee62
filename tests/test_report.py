"""`flywheel report`: iterations compared on one benchmark, paired by seed, with intervals and CI gates."""

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.errors import GateFailed, UsageError
from flywheel.report import check_gates, compare_reports, mcnemar_exact, wilson_interval


def test_known_intervals_and_p_values():
    assert wilson_interval(0, 30) == pytest.approx((0.0, 0.1135), abs=1e-4)
    assert wilson_interval(15, 30) == pytest.approx((0.3315, 0.6685), abs=1e-4)
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64) and mcnemar_exact(1, 5) == pytest.approx(14 / 64)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0


@given(st.integers(1, 500).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_a_wilson_interval_holds_the_rate_inside_zero_to_one(case):
    successes, trials = case
    low, high = wilson_interval(successes, trials)
    assert 0 <= low <= successes / trials <= high <= 1


@given(st.integers(0, 60), st.integers(0, 60))
def test_the_exact_test_is_symmetric_and_a_probability(gained, lost):
    p = mcnemar_exact(gained, lost)
    assert p == mcnemar_exact(lost, gained) and 0 < p <= 1


def test_iterations_are_paired_by_seed(write_report, tmp_path):
    first = write_report(tmp_path / "a.json", [True, False, False, True, False], policy="pi@v1")
    second = write_report(tmp_path / "b.json", [True, True, True, False, False], policy="pi@v2",
                          datasets=("D_uni@v1", "D_corr@v1"))
    comparison = compare_reports([first, second])
    assert [it.successes for it in comparison.iterations] == [2, 3]
    change = comparison.changes[0]
    assert (change.gained, change.lost) == ((10_001, 10_002), (10_003,)) and change.p_value == pytest.approx(1.0)
    assert comparison.iterations[1].trained_on == ("D_uni@v1", "D_corr@v1")
    row = comparison.to_json()["iterations"][1]
    assert row["vs_previous"]["gained"] == [10_001, 10_002] and row["recipe"] == "uni-ahfe"
    assert comparison.benchmark["seed"] == 10_000 and comparison.benchmark["trials"] == 5


@pytest.mark.parametrize("changed, message", [
    (dict(seed=0), "seed 0 differs"),
    (dict(objects="unseen"), "objects 'unseen' differs"),
    (dict(occluded=("wrist",)), "occluded"),
    (dict(outcomes=[True] * 4), "trials 4 differs"),
])
def test_reports_of_other_benchmarks_are_refused(write_report, tmp_path, changed, message):
    first = write_report(tmp_path / "a.json", [True] * 5)
    other = write_report(tmp_path / "b.json", changed.pop("outcomes", [False] * 5), **changed)
    with pytest.raises(UsageError, match=message):
        compare_reports([first, other])


def test_malformed_reports_are_named(tmp_path):
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text(json.dumps({"policy": "x"}))
    with pytest.raises(UsageError, match="bad.json: not a JSON evaluation report"):
        compare_reports([tmp_path / "bad.json"])
    with pytest.raises(UsageError, match="other.json: field 'request' is missing"):
        compare_reports([tmp_path / "other.json"])
    with pytest.raises(UsageError, match="missing.json: no such report"):
        compare_reports([tmp_path / "missing.json"])
    (tmp_path / "list.json").write_text("[1, 2]")  # said "field list indices must be integers ... is missing"
    with pytest.raises(UsageError, match=r"list.json: not laid out as a `flywheel eval --report` file \(list indices"):
        compare_reports([tmp_path / "list.json"])


def test_gates_pass_and_fail_on_the_newest_iteration(write_report, tmp_path):
    strong = write_report(tmp_path / "a.json", [True] * 10)
    weak = write_report(tmp_path / "b.json", [False] * 8 + [True] * 2, policy="pi@v2")
    check_gates(compare_reports([weak, strong]), fail_below=0.8, fail_on_regression=True)
    regressed = compare_reports([strong, weak])
    with pytest.raises(GateFailed, match=r"pi@v2: 2/10 \(20%\) is below --fail-below 0.5"):
        check_gates(regressed, fail_below=0.5)
    with pytest.raises(GateFailed, match=r"lost 8 trials and gained 0 against pi@v1 \(McNemar p = 0.008"):
        check_gates(regressed, fail_on_regression=True)
    mild = write_report(tmp_path / "c.json", [True] * 7 + [False] * 3, policy="pi@v3")
    check_gates(compare_reports([strong, mild]), fail_on_regression=True)  # 3 lost, none gained: p = 0.25
    with pytest.raises(UsageError, match="between 0 and 1"):
        check_gates(regressed, fail_below=80)
