"""Baselines: the reference predictors that need no learning (and, later, the dense pipeline)."""
