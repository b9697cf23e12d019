"""A simulated fleet as OS processes: the launcher (``launcher``; its children die with it
through ``swarm.lifeline``), the hostile-peer injector (``inject``) and the outcomes of
process faults (``fault_metrics``)."""

__all__ = ["fault_metrics", "inject", "launcher"]
