"""The README's promises: the demo runs end to end, and CI runs exactly the README's test command."""

import json
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_demo_runs_end_to_end_in_a_named_workspace(tmp_path, flywheel_process):
    done = flywheel_process("demo", str(tmp_path / "demo-ws"), "--json", "--quiet")
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    assert summary["verify_ok"] is True
    assert summary["versions"] == ["D_lstm@v1", "D_uni@v1", "D_uni@v2"]
    assert summary["derived"] == ["D_uni_orient@v1", "D_uni_orient_ok@v1"]
    restated = summary["restated"]  # verify --stats finds LeRobot's averaged quantiles; restat writes the frames'
    assert restated["found"] and restated["found"][0].startswith("meta/stats.json: q01, ")
    assert (restated["restated"], restated["ok"]) == ("D_uni_restat@v1", True)
    assert summary["imported"] == "D_real@v1"
    converted = summary["converted"]  # a LeRobot v2.1 folder, through LeRobot's converter, then restat
    assert (converted["version"], converted["restated"]) == ("D_old@v1", "D_old@v2")
    assert "observation.state" in converted["without_quantiles"]
    assert summary["policy"] == "lstm_copilot@v1"
    assert (tmp_path / "demo-ws" / "policies" / "lstm_copilot" / "v1" / "model.safetensors").is_file()
    assert (tmp_path / "demo-ws" / "datasets" / "D_uni" / "v2" / "meta" / "info.json").is_file()
    page = tmp_path / "demo-ws" / "eval" / "report.md"
    assert summary["evaluated"]["report"] == str(page) and "| 1 | pi_uni@v1 | D_uni_rig@v1 |" in page.read_text()
    assert summary["corrected"] == ["D_corr@v1", "D_uni_1@v1"]  # a corrective session, and the next training set
    turn = summary["iterated"]  # one `flywheel iterate` turn made them, then π^(2) and the comparison
    assert turn["policy"] == "pi_uni@v2" and "pi_uni@v2" in Path(turn["report"]).read_text()
    assert json.loads(Path(turn["record"]).read_text())["done"]["merge"]["version"] == "D_uni_1@v1"
    assert Path(turn["episode_svg"]).read_text().count("<image ") == 6 * 3  # the session's episode, for review
    assert summary["shared"]["copied"][-1] == "D_uni_1@v1" and summary["shared"]["verify_ok"]  # pushed, with history
    repaired = summary["repaired"]  # a video written over through its link, then restored from the pushed copy
    assert repaired["damaged"] >= 2 and repaired["restored"] == repaired["damaged"] and repaired["verify_ok"]


def test_ci_runs_the_readme_test_command_verbatim():
    readme = (REPO / "README.md").read_text()
    ci_lines = [line for line in (REPO / ".ci" / "run").read_text().splitlines() if line and not line.startswith(("#", "set ", "cd "))]
    assert len(ci_lines) == 1
    blocks = re.findall(r"```(?:bash|sh)?\n(.*?)```", readme, flags=re.S)
    commands = [line for block in blocks for line in block.splitlines() if line.startswith("python3.11 -m venv")]
    assert len(commands) == 2, commands
    assert ci_lines[0] in commands
    assert any(command.endswith("flywheel demo") for command in commands)
