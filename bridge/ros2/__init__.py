"""The ROS 2 backend (``swarm-bridge ros2``): an existing base driver (kobuki_ros) through rclpy.

``backend.Ros2Backend`` publishes geometry_msgs/Twist on the command topic (default
``commands/velocity``) and consumes nav_msgs/Odometry (default ``odom``); ``fake_base.FakeBase``
is a unicycle node standing in for kobuki_ros (``swarm-bridge ros2-fake-base``). rclpy comes from the
optional extra ``ros2`` (``pip install -e '.[ros2]'``); ``rclpy_available()`` says whether it
imports here.
"""

from __future__ import annotations

__all__ = ["rclpy_available",
           # modules
           "backend", "fake_base", "fixes", "safety"]


def rclpy_available() -> tuple[bool, str]:
    """(True, "") when rclpy and the message packages of the backend (geometry_msgs, nav_msgs,
    diagnostic_msgs) import, else (False, why)."""
    try:
        import rclpy  # noqa: F401
        from diagnostic_msgs.msg import DiagnosticArray  # noqa: F401
        from geometry_msgs.msg import Twist  # noqa: F401
        from nav_msgs.msg import Odometry  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - ImportError, or a missing shared library
        return False, (f"rclpy is not usable here ({type(exc).__name__}: {exc}); install the "
                       "extra: pip install -e '.[ros2]'")
    return True, ""
