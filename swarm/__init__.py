"""The robot's agent: geometry of guaranteed power Voronoi cells, estimation, control, runtime."""
