"""LeRobot policy plugin: importing it registers `--policy.type=flywheel_vla` with LeRobot.

LeRobot 0.4.4's `register_third_party_plugins` imports every installed distribution whose name starts
with `lerobot_policy_`; the config registers itself, and LeRobot finds `modeling_flywheel_vla` and
`processor_flywheel_vla` next to it by name.
"""

from lerobot_policy_flywheel.configuration_flywheel_vla import FlywheelVLAConfig

__all__ = ["FlywheelVLAConfig"]
