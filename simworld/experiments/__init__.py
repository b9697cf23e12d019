"""Fault-injection experiments: suites of fault cases run on real fleets (docs/experiments.md)."""
