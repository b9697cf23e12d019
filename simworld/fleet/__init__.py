"""A simulated fleet as OS processes: the launcher (``launcher``), the hostile-peer injector
(``inject``) and the outcomes of process faults (``fault_metrics``)."""

__all__ = ["fault_metrics", "inject", "launcher"]
