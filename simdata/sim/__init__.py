"""Simulation: highway-env scenes with our traffic, rolled out into EpisodeTraces (simdata.scene).

simulate_episode(cfg, scenario, seed) is the entry point; Episode exposes the loop step by step.
"""

from simdata.sim.rollout import Episode, simulate_episode

__all__ = ["Episode", "simulate_episode"]
