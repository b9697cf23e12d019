"""The simulator: the world the agents run in, in one process or as a fleet of processes.

``world`` (pure physics and localisation), ``lockstep`` (the whole fleet in one process, every
agent stepped at the control rate), ``process`` (the world as a process: drive node, server,
recorder), ``fleet`` (launcher, injector, fault outcomes), ``experiments`` (fault-injection
suites on real fleets), ``outputs`` (reports, MCAP, live view), ``run`` (lockstep runs with their
outputs), ``stepping`` (the lockstep world one step at a time), ``api`` (the notebook API:
load, run, step, read, plot), ``coverage_env`` (a PettingZoo environment over the stepper) and
``cli`` (the ``simworld`` command). Nothing is imported eagerly: import the module
you need.
"""

__all__ = ["api", "cli", "coverage_env", "experiments", "fleet", "lockstep", "outputs", "process",
           "run", "stepping", "world"]
