"""A simulated fleet as OS processes: the launcher, the hostile-peer injector and fault outcomes."""
