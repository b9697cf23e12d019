"""What runs leave behind: run reports and figures (``report``), MCAP replays (``mcap``) and the
live view of a running fleet (``live``)."""

__all__ = ["live", "mcap", "report", "ros2_view"]
