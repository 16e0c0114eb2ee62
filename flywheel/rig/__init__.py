"""The PyBullet rig: generated robots, tactile synthesis, cameras, objects, scenes, IK teleop and sessions."""
