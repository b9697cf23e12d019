"""Drive layer on the robot: connects an agent to a Kobuki base over serial or to ROS 2 topics.

Layers, each importing only those before it (docs/bridge.md, "Layout"): ``link`` (the
DriveLink interface and its data) and ``acceleration_limiter``; ``core`` (the
backend-independent drive core); ``config``; ``external_odometry``; ``backend`` (what the
backends share) and ``zenoh_link`` (the agent link); the backends ``kobuki`` and ``ros2``;
``cli`` and ``fleet``.
"""

__all__ = ["acceleration_limiter", "backend", "cli", "config", "core", "external_odometry",
           "fleet", "kobuki", "link", "ros2", "zenoh_link"]
