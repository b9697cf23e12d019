"""What runs leave behind: run reports and figures, MCAP replays and the live view."""
