"""Fault-injection experiments: suites of fault cases run on real fleets (docs/experiments.md).

``suite`` (the suite file and its runs), ``runner`` (running them and their metrics), ``serial``
(the serial-device-loss rig), ``criteria`` (pass criteria), ``report`` (report.md and figures)
and ``cli`` (``simworld experiments``).
"""

__all__ = ["cli", "criteria", "report", "runner", "serial", "suite"]
