"""Outputs and inputs of a simulation: top-down pictures, rerun recordings, ROS 2 MCAP bags, and ROS bags
converted into the DROW format."""
