"""RL Baselines3 Zoo examples: hyperparameter YAMLs for OT + ADS and a Reacher demo recorder."""
