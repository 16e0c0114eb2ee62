"""A saved policy's config.json read as LeRobot reads it, without LeRobot's leftover temporary file."""

from __future__ import annotations

import pytest

from flywheel.errors import IntegrityError
from flywheel.policies.config_file import CONFIG, read_config_fields, read_policy_config


def test_a_saved_config_reads_as_lerobot_reads_it_and_leaves_nothing_behind(tmp_path, private_temp):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot_policy_flywheel import FlywheelVLAConfig

    saved = FlywheelVLAConfig(chunk_size=8, n_action_steps=4, ahfe=True, sample_average=3)
    saved._save_pretrained(tmp_path)
    config = read_policy_config(tmp_path / CONFIG)
    assert [path for path in private_temp.iterdir() if path.is_file()] == []
    assert type(config) is FlywheelVLAConfig and config == saved
    assert config == PreTrainedConfig.from_pretrained(tmp_path)  # what LeRobot's own loading gives


@pytest.mark.parametrize("content, reason", [
    ("{", "Expecting property name"),
    ('{"type": "flywheel_vla", "no_such_setting": 1}', "no_such_setting"),
    ('{"type": "no_such_policy"}', "no_such_policy"),
    ("[]", "Expected a dict"),
    ('{"type": "flywheel_vla", "chunk_size": "many"}', "chunk_size"),
])
def test_a_damaged_config_is_one_line_naming_the_file(tmp_path, content, reason):
    import lerobot_policy_flywheel  # noqa: F401 - registers flywheel_vla, as loading a policy does first

    (tmp_path / CONFIG).write_text(content)
    with pytest.raises(IntegrityError, match=rf"{CONFIG}: not a readable policy config \(.*{reason}") as raised:
        read_policy_config(tmp_path / CONFIG)
    assert str(tmp_path) in str(raised.value) and "\n" not in str(raised.value)


@pytest.mark.parametrize("read", [read_policy_config, read_config_fields])
def test_a_missing_config_is_one_line_naming_the_file(tmp_path, read):
    with pytest.raises(IntegrityError, match=rf"{CONFIG}: not a readable policy config .*policies pull"):
        read(tmp_path / CONFIG)


@pytest.mark.parametrize("content, reason", [("{", "Expecting property name"), ("[]", "an array, not a JSON object"),
                                             ('"text"', "a string, not a JSON object"), ("3", "a number")])
def test_config_fields_are_read_without_lerobot_and_refused_as_the_config_is(tmp_path, content, reason):
    (tmp_path / CONFIG).write_text('{"type": "flywheel_vla", "input_features": {}}')
    assert read_config_fields(tmp_path / CONFIG) == {"type": "flywheel_vla", "input_features": {}}
    (tmp_path / CONFIG).write_text(content)
    with pytest.raises(IntegrityError, match=rf"{CONFIG}: not a readable policy config \({reason}"):
        read_config_fields(tmp_path / CONFIG)
