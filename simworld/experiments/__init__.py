"""Fault-injection experiments: suites of fault cases run on real fleets (docs/experiments.md).

``suite`` (the suite file and its runs), ``runner`` (running them and their metrics), ``serial``
(the serial-device-loss rig), ``criteria`` (pass criteria), ``report`` (report.md and figures),
``executor`` (runs as data on a local pool or a Dask cluster, one result file per run),
``table`` (results.csv), ``lockstep_task`` (lockstep runs as tasks) and ``cli``
(``simworld experiments``).
"""

__all__ = ["cli", "criteria", "executor", "lockstep_task", "report", "runner", "serial", "suite",
           "table"]
