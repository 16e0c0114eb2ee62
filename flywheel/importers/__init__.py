"""Importing real robot recordings (ROS 1 bags, ROS 2 bags, MCAP files) as dataset versions."""
