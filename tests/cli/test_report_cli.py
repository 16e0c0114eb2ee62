"""`flywheel report`: a thin layer that prints the comparison, writes files, and gates CI by exit code."""

import json

from flywheel.cli.main import EXIT_CODES
from flywheel.errors import GateFailed, UsageError


def test_report_writes_markdown_and_svg_and_gates_by_exit_code(cli, write_report, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no workspace is needed to compare report files
    old = write_report(tmp_path / "v1.json", [True] * 6 + [False] * 4, policy="pi@v1")
    new = write_report(tmp_path / "v2.json", [True] * 9 + [False], policy="pi@v2")
    code, out, _ = cli("report", str(old), str(new), "--markdown", "r.md", "--svg", "r.svg")
    assert code == 0 and "9/10 (90%)" in out and "+3 / -0" in out
    assert "| 2 | pi@v2 |" in (tmp_path / "r.md").read_text() and (tmp_path / "r.svg").read_text().startswith("<svg")
    code, out, _ = cli("report", str(old), str(new), "--json", "--fail-on-regression", "--fail-below", "0.9")
    assert code == 0 and json.loads(out)["iterations"][1]["vs_previous"]["gained"] == [10_006, 10_007, 10_008]
    code, out, err = cli("report", str(new), str(old), "--fail-below", "0.9")
    assert code == EXIT_CODES[GateFailed] == 8 and "6/10" in out  # the table is printed before the gate says no
    assert err.count("\n") == 1 and "is below --fail-below 0.9" in err
    code, out, err = cli("report", str(old), "--fail-below", "80", "--markdown", "bad.md")
    assert code == EXIT_CODES[UsageError] and "between 0 and 1" in err and out == ""
    assert not (tmp_path / "bad.md").exists()  # refused before anything was written
    code, _, err = cli("report", str(old), "nowhere.json")
    assert code == EXIT_CODES[UsageError] and "nowhere.json: no such report" in err and err.count("\n") == 1
    code, out, err = cli("report", str(old), "--markdown", "r.md", "--svg", "missing/r.svg")
    assert code == EXIT_CODES[UsageError] and "--svg missing/r.svg: folder missing does not exist" in err and out == ""
    assert "| 2 | pi@v2 |" in (tmp_path / "r.md").read_text()  # neither file written: the earlier one stays
