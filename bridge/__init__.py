"""Drive layer on the robot: connects an agent to a Kobuki base over serial or to ROS 2 topics."""
