"""Simulation: scenarios, the simulated world, the launcher, replay and benchmarks."""
