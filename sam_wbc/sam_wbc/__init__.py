"""SAM hierarchical impedance-based whole-body controller, teleoperation (sensor_msgs/Joy) and preprogrammed trajectories."""
