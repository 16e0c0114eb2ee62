"""Fixtures shared by every test: small real LeRobot datasets, stores and workspaces."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr
from flywheel.store.store import Store
from flywheel.workspace import init_workspace

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def sample_source(tmp_path_factory) -> Path:
    """A finalized LeRobot v3.0 dataset with a video feature; never modify it (use `source_copy`)."""
    root = tmp_path_factory.mktemp("samples") / "sample_a"
    with quiet_native_stderr():
        return create_sample_dataset(root, SampleSpec(episodes=2, frames_per_episode=10, seed=0), repo_id="test/a")


@pytest.fixture(scope="session")
def other_source(tmp_path_factory) -> Path:
    """A second dataset with the same schema and different content."""
    root = tmp_path_factory.mktemp("samples") / "sample_b"
    with quiet_native_stderr():
        return create_sample_dataset(root, SampleSpec(episodes=3, frames_per_episode=8, seed=7), repo_id="test/b")


@pytest.fixture
def source_copy(sample_source, tmp_path) -> Path:
    """A private, writable copy of `sample_source` that a test may damage."""
    destination = tmp_path / "source_copy"
    shutil.copytree(sample_source, destination)
    return destination


def _variant(source: Path, destination: Path, marker: str, *, extra_bytes: int = 0) -> Path:
    """A copy of `source` made distinct by one extra file (datasets may carry extra files, e.g. notes)."""
    shutil.copytree(source, destination)
    (destination / "NOTES.txt").write_text(marker)
    if extra_bytes:
        (destination / "blob.bin").write_bytes(os.urandom(extra_bytes))
    return destination


@pytest.fixture
def variant():
    return _variant


@pytest.fixture
def store(tmp_path) -> Store:
    with Store.open(tmp_path / "datasets") as opened:
        yield opened


@pytest.fixture
def workspace(tmp_path, monkeypatch) -> Path:
    """A fresh workspace, made the current directory, with no FLYWHEEL_* variables in the way."""
    for name in list(os.environ):
        if name.startswith("FLYWHEEL_"):
            monkeypatch.delenv(name)
    folder = init_workspace(tmp_path / "ws")
    monkeypatch.chdir(folder)
    return folder


def _run_flywheel(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None,
                  timeout: float = 300) -> subprocess.CompletedProcess:
    """The CLI in a child process (for exit codes, imports and crash tests)."""
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("FLYWHEEL_")}
    full_env.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "flywheel", *args], cwd=cwd, env=full_env,
        capture_output=True, text=True, timeout=timeout,
    )


@pytest.fixture
def flywheel_process():
    return _run_flywheel


@pytest.fixture
def algebra_store(store, sample_source, other_source):
    """A store holding D_a (2 episodes x 10 frames) and D_b (3 episodes x 8 frames), same schema."""
    from flywheel.store.add import add_dataset

    add_dataset(store, "D_a", sample_source)
    add_dataset(store, "D_b", other_source)
    return store


@pytest.fixture
def cli(capsys):
    """Run `flywheel ARGS...` in this process; returns (exit code, stdout, stderr)."""
    from flywheel.cli.main import main

    def run(*args: str) -> tuple[int, str, str]:
        code = main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return run
