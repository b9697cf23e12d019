"""Simulated world: lockstep fleet simulation, a physics process for agent processes, and the fleet launcher."""
