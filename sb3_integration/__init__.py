"""Stable-Baselines3 integration: relabelling replay buffer, live-gamma callback, DrQ policies."""
