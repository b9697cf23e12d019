"""A simulated fleet as OS processes: the launcher (``launcher``), the children's tie to it
(``lifeline``: they die with it), the hostile-peer injector (``inject``) and the outcomes of
process faults (``fault_metrics``)."""

__all__ = ["fault_metrics", "inject", "launcher", "lifeline"]
