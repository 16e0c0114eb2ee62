"""LeRobot policy plugin: importing it registers `--policy.type=flywheel_vla` (the CPU π0-style VLA) and
`--policy.type=flywheel_pi0` (LeRobot's π0 with tactile tokens and AHFE) with LeRobot.

LeRobot 0.4.4's `register_third_party_plugins` imports every installed distribution whose name starts
with `lerobot_policy_`; the configs register themselves, and LeRobot finds `modeling_<type>` and
`processor_<type>` next to them by name.
"""

from lerobot_policy_flywheel.configuration_flywheel_pi0 import FlywheelPI0Config
from lerobot_policy_flywheel.configuration_flywheel_vla import FlywheelVLAConfig

__all__ = ["FlywheelPI0Config", "FlywheelVLAConfig"]
