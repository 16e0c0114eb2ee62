"""Fixtures for the importer tests; the recordings themselves come from flywheel.sample_recordings."""

from __future__ import annotations

from pathlib import Path

import pytest

from flywheel import sample_recordings as samples


@pytest.fixture
def mapping_file(tmp_path):
    def make(camera_topic: str = "/wrist/image", text: str = samples.SAMPLE_MAPPING) -> Path:
        path = tmp_path / f"mapping-{abs(hash((camera_topic, text)))}.toml"
        path.write_text(text.replace("TOPIC", camera_topic))  # the sample mapping names its camera TOPIC
        return path

    return make


@pytest.fixture
def recordings():
    return samples.WRITERS


@pytest.fixture
def truth():
    """The values the scene's messages carry, to compare imported frames against."""
    from types import SimpleNamespace

    return SimpleNamespace(start_ns=samples.START_NS, arm=samples.arm_position, tactile=samples.tactile,
                           camera=samples.camera, suffix=samples.SUFFIX)
