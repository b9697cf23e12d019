"""The mission model: workspace, density, robots and agent parameters, as a scenario file states them.

Robots, the bridge and deploy read scenarios here; the simulator (``simworld``) adds only what a
simulation needs (physics, sensing, the world process, the fleet launcher). The geometry and agent
objects of a scenario come from :mod:`swarm.mission.build`, which imports the numeric kernels;
this package's face does not, so that reading a scenario stays cheap.
"""

from swarm.mission.scenario import Scenario, bundled_scenarios, load_scenario, parse_scenario, resolve_scenario

__all__ = ["Scenario", "bundled_scenarios", "load_scenario", "parse_scenario", "resolve_scenario"]
