"""The robot's agent: geometry of guaranteed power Voronoi cells, estimation, control, runtime.

Importing the package imports none of its parts; ``__all__`` names them all (subpackages and
modules, tests/test_package_faces.py keeps the list whole).
"""

__all__ = [
    "agent", "angles", "arrays", "cli", "compile_progress", "config", "control", "cpu", "estimation",
    "geometry", "gossip", "host", "impairment", "kernel_cache", "kernels", "keys", "lifeline",
    "locality", "mission", "neighbours", "node", "plausibility", "ratelog", "rooms", "runtime",
    "safety", "signals", "tiles", "transport", "validation", "version", "viz", "weights", "wire",
]
