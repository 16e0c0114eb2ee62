"""The `flywheel` command line: conventions, output shapes, errors and exit codes."""

import json
import re
import subprocess
import os
import sys

import pytest

from flywheel.cli.main import EXIT_CODES, build_parser, main
from flywheel.errors import IntegrityError, InvalidDatasetError, NotFoundError, UsageError, WorkspaceError


def _walk_parsers(parser, path=()):
    yield path, parser
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                yield from _walk_parsers(sub, (*path, name))


def test_every_level_has_help_with_an_example(capsys):
    levels = list(_walk_parsers(build_parser()))
    assert len(levels) > 10
    for path, parser in levels:
        with pytest.raises(SystemExit) as done:
            main([*path, "--help"])
        assert done.value.code == 0
        example = capsys.readouterr().out.partition("example:\n  ")[2]
        assert "flywheel " in example, path


def test_version(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.startswith("flywheel 0.")


def test_add_show_log_list_path_as_json(cli, workspace, sample_source, other_source):
    code, out, _ = cli("datasets", "add", "D_uni", str(sample_source), "-m", "first", "--tag", "base", "--json")
    assert code == 0 and json.loads(out)["new_version"] is True
    assert cli("datasets", "add", "D_uni", str(other_source), "--quiet")[0] == 0
    code, out, _ = cli("datasets", "show", "D_uni@base", "--json")
    shown = json.loads(out)
    for field in ("name", "version", "id", "episodes", "frames", "fps", "features", "tasks", "bytes", "path",
                  "parents", "operation", "tags", "created"):
        assert field in shown, field
    assert (shown["name"], shown["version"], shown["episodes"], shown["frames"], shown["fps"]) == ("D_uni", "v1", 2, 20, 30)
    assert shown["features"]["observation.tactile.force"] == {"dtype": "float32", "shape": [5, 3]}
    assert shown["operation"]["name"] == "add" and shown["tags"] == ["base"] and shown["parents"] == []
    code, out, _ = cli("datasets", "log", "D_uni", "--json")
    assert [v["version"] for v in json.loads(out)] == ["v2", "v1"]
    code, out, _ = cli("datasets", "list", "--json")
    assert [(d["name"], d["versions"], d["latest"]["version"]) for d in json.loads(out)] == [("D_uni", 2, "v2")]
    code, out, _ = cli("datasets", "path", f"D_uni@{shown['id'][:10]}")
    assert out.strip() == shown["path"] == str(workspace / "datasets" / "D_uni" / "v1")
    code, out, _ = cli("datasets", "show", "D_uni")
    assert "D_uni@v2" in out and "observation.state" in out


def test_human_output_of_list_and_log(cli, workspace, sample_source):
    assert "no datasets" in cli("datasets", "list")[1]
    cli("datasets", "add", "D_hand", str(sample_source), "-m", "hello")
    code, out, _ = cli("datasets", "list")
    assert out.splitlines()[0].split()[:3] == ["NAME", "LATEST", "VERSIONS"] and "D_hand" in out
    logged = cli("datasets", "log", "D_hand")[1].splitlines()
    assert logged[0].endswith("  add · 2 episodes, 20 frames") and logged[1] == "    hello"
    assert cli("episodes", "set", "D_hand", "--episode", "1", "success=false", "--quiet")[0] == 0
    assert cli("datasets", "show", "D_hand")[1].splitlines()[2] == "  success  0 true, 1 false, 1 unknown"
    assert json.loads(cli("datasets", "show", "D_hand@v1", "--json")[1])["success"] == {"true": 0, "false": 0,
                                                                                       "unknown": 2}


@pytest.mark.parametrize(
    "args, error, fragment",
    [
        (["datasets", "show", "D_missing"], NotFoundError, "no dataset named 'D_missing'"),
        (["datasets", "show", "../x"], UsageError, "invalid dataset name '../x'"),
        (["datasets", "add", "D_x", "/definitely/not/here"], InvalidDatasetError, "/definitely/not/here"),
        (["datasets", "log", ""], UsageError, "empty dataset name"),
    ],
)
def test_errors_are_one_line_with_their_exit_code(cli, workspace, args, error, fragment):
    code, out, err = cli(*args)
    assert code == EXIT_CODES[error]
    assert err.count("\n") == 1 and fragment in err and err.startswith("flywheel: error: ")


def test_verify_exit_code_reports_damage(cli, workspace, sample_source):
    cli("datasets", "add", "D_uni", str(sample_source))
    code, out, _ = cli("datasets", "verify", "--json")
    assert code == 0 and json.loads(out)["ok"] is True
    code, out, _ = cli("datasets", "verify", "--quick")
    files = int(re.search(r"(\d+) files", out).group(1))
    assert code == 0 and f"({files} unchanged since last found intact, not read)" in out and out.endswith(": ok\n")
    stats = workspace / "datasets" / "D_uni" / "v1" / "meta" / "stats.json"
    os.chmod(stats, 0o644)
    stats.write_text("{}")
    code, out, err = cli("datasets", "verify", "D_uni", "--json")
    assert code == EXIT_CODES[IntegrityError]
    assert json.loads(out)["problems"][0] == {"version": "D_uni@v1", "kind": "changed", "path": "meta/stats.json",
                                             "detail": json.loads(out)["problems"][0]["detail"]}
    code, out, _ = cli("datasets", "verify", "D_uni")
    assert code == EXIT_CODES[IntegrityError] and "`flywheel datasets repair` restores damaged" in out
    code, out, _ = cli("datasets", "repair")  # written through its only link: no intact copy here
    assert code == EXIT_CODES[IntegrityError] and "cannot restore D_uni@v1/meta/stats.json" in out


def test_rm_gc_export_tag_untag(cli, workspace, sample_source, tmp_path):
    cli("datasets", "add", "D_uni", str(sample_source), "--tag", "keep")
    assert cli("datasets", "rm", "D_uni@v1")[0] == 6
    assert cli("datasets", "untag", "D_uni", "keep")[0] == 0
    assert cli("datasets", "tag", "D_uni", "again", "--json")[0] == 0
    assert cli("datasets", "export", "D_uni@again", str(tmp_path / "out"))[0] == 0
    assert (tmp_path / "out" / "meta" / "info.json").is_file()
    cli("datasets", "untag", "D_uni", "again")
    assert cli("datasets", "rm", "D_uni@v1")[0] == 0
    code, out, _ = cli("datasets", "gc", "--json")
    assert code == 0 and json.loads(out)["objects"] > 0


def test_workspace_is_found_upwards_from_env_or_flag(cli, workspace, tmp_path, monkeypatch):
    nested = workspace / "a" / "b"
    nested.mkdir(parents=True)
    monkeypatch.chdir(nested)
    code, out, _ = cli("config", "--json")
    assert json.loads(out)["workspace"] == str(workspace)
    monkeypatch.chdir(tmp_path)
    assert cli("config")[0] == EXIT_CODES[WorkspaceError]
    monkeypatch.setenv("FLYWHEEL_WORKSPACE", str(workspace))
    assert json.loads(cli("config", "--json")[1])["workspace"] == str(workspace)
    monkeypatch.delenv("FLYWHEEL_WORKSPACE")
    assert json.loads(cli("--workspace", str(workspace), "config", "--json")[1])["workspace"] == str(workspace)
    assert json.loads(cli("config", "--workspace", str(workspace), "--json")[1])["workspace"] == str(workspace)


def test_config_precedence_file_then_env_then_flags(cli, workspace, monkeypatch):
    (workspace / "flywheel.toml").write_text('[store]\npath = "from_file"\n[user]\nname = "filer"\n')
    settings = json.loads(cli("config", "--json")[1])["settings"]
    assert settings["store.path"] == {"value": "from_file", "origin": str(workspace / "flywheel.toml")}
    assert settings["policies.path"]["origin"] == "default"
    monkeypatch.setenv("FLYWHEEL_STORE_PATH", "from_env")
    monkeypatch.setenv("FLYWHEEL_UI_PROGRESS", "0")
    settings = json.loads(cli("config", "--json")[1])["settings"]
    assert settings["store.path"] == {"value": "from_env", "origin": "env FLYWHEEL_STORE_PATH"}
    assert settings["ui.progress"]["value"] is False
    data = json.loads(cli("config", "--store", "/tmp/flag_store", "--json")[1])
    assert data["settings"]["store.path"]["origin"] == "flag --store"
    assert data["resolved"]["store"] == "/tmp/flag_store"


def test_bad_config_is_named(cli, workspace):
    (workspace / "flywheel.toml").write_text("[store]\npth = 1\n")
    code, _, err = cli("config")
    assert code == EXIT_CODES[WorkspaceError] and "unknown setting 'store.pth'" in err
    (workspace / "flywheel.toml").write_text('[store]\npath = ""\n')  # was the workspace folder itself
    code, _, err = cli("datasets", "list")
    assert code == EXIT_CODES[WorkspaceError] and "store.path is empty; give a folder (the default is 'datasets')" in err
    (workspace / "flywheel.toml").write_text('[cache]\nframes_limit = "50 gigs"\n')
    code, _, err = cli("datasets", "list")
    assert code == EXIT_CODES[WorkspaceError] and err.count("\n") == 1
    assert f"{workspace / 'flywheel.toml'}: cache.frames_limit: '50 gigs' is not a size" in err and "e.g. \"50GB\"" in err


def test_init_refuses_an_existing_workspace(cli, tmp_path):
    assert cli("init", str(tmp_path / "w"))[0] == 0
    for folder in ("datasets", "policies"):
        assert (tmp_path / "w" / folder).is_dir()
    code, _, err = cli("init", str(tmp_path / "w"))
    assert code == 6 and "already a Flywheel workspace" in err


READ_ONLY = [["datasets", "list"], ["datasets", "show", "D_uni"], ["datasets", "log", "D_uni"],
             ["datasets", "path", "D_uni"], ["--version"], ["datasets", "--help"], ["config"],
             ["episodes", "D_uni", "--where", "length > 3"], ["episodes", "D_uni", "--by", "source"],
             ["datasets", "du"], ["datasets", "lineage", "D_uni"], ["benchmarks"], ["status"],
             ["datasets", "stats", "D_uni"]]
READ_DATA = [["episodes", "show", "D_uni", "--episode", "0", "--svg", "episode.svg"]]  # parquet and video: no more


def test_reading_commands_never_import_torch_or_lerobot(workspace, sample_source, other_source, flywheel_process):
    assert flywheel_process("datasets", "add", "D_uni", str(sample_source), cwd=workspace).returncode == 0
    probe = (
        "import sys, runpy\n"
        "sys.argv = ['flywheel'] + sys.argv[1:]\n"
        "try:\n    runpy.run_module('flywheel', run_name='__main__')\n"
        "except SystemExit as e:\n    code = e.code\n"
        "heavy = sorted(m for m in ('torch', 'lerobot', 'lerobot.datasets.utils', 'pandas', 'av', 'datasets') "
        "if m in sys.modules)\n"
        "print('HEAVY=' + ','.join(heavy), file=sys.stderr)\n"
    )
    for args in READ_ONLY:
        done = subprocess.run([sys.executable, "-c", probe, *args], cwd=workspace, capture_output=True, text=True)
        assert "HEAVY=\n" in done.stderr, (args, done.stderr)
    for args in READ_DATA:
        done = subprocess.run([sys.executable, "-c", probe, *args], cwd=workspace, capture_output=True, text=True)
        assert "HEAVY=av,pandas\n" in done.stderr, (args, done.stderr)
    # checking, comparing and exporting read tables and videos, but need nothing of torch (6 s here)
    assert flywheel_process("datasets", "add", "D_two", str(other_source), cwd=workspace).returncode == 0
    for args in (["datasets", "verify"], ["diff", "D_uni", "D_two"], ["datasets", "export", "D_uni", str(workspace / "out")]):
        done = subprocess.run([sys.executable, "-c", probe, *args], cwd=workspace, capture_output=True, text=True)
        heavy = done.stderr.rpartition("HEAVY=")[2].strip().split(",")
        assert done.returncode == 0 and "torch" not in heavy and "lerobot" not in heavy, (args, done.stderr)
    # adding (its statistics summary) and deriving versions use LeRobot's statistics code, but not the 4 s of
    # torch, torchvision and HF datasets its sibling module lerobot.datasets.utils imports (flywheel.lerobot_stats)
    for args in (["datasets", "add", "D_three", str(other_source)], ["merge", "D_uni", "D_two", "--into", "D_m"],
                 ["filter", "D_m", "--where", "episode_index > 0", "--into", "D_f"],
                 ["split", "D_m", "--into", "D_s1=0.5", "--into", "D_s2=0.5"],
                 ["trim", "D_m", "--episode", "0", "--frames", "2:6", "--into", "D_t"],
                 ["resample", "D_m", "--fps", "15", "--into", "D_r"],
                 ["select", "D_m", "--drop", "observation.effort", "--into", "D_sel"],
                 ["restat", "D_m", "--into", "D_re"], ["datasets", "verify", "--stats", "D_re"]):
        done = subprocess.run([sys.executable, "-c", probe, *args], cwd=workspace, capture_output=True, text=True)
        heavy = done.stderr.rpartition("HEAVY=")[2].strip().split(",")
        assert done.returncode == 0 and "torch" not in heavy and "lerobot.datasets.utils" not in heavy, (args, done.stderr)


def test_paths_that_cannot_be_written_are_named_in_one_line(cli, workspace, sample_source, tmp_path):
    cli("datasets", "add", "D_uni", str(sample_source))
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    code, _, err = cli("datasets", "export", "D_uni", str(blocker / "out"))
    assert code == EXIT_CODES[UsageError] and err.count("\n") == 1
    assert f"{blocker / 'out'}: cannot create it there" in err
    code, _, err = cli("--store", str(blocker / "store"), "datasets", "list")  # an OSError the commands do not expect
    assert code == 1 and err.count("\n") == 1 and err.startswith(f"flywheel: error: {blocker}")
