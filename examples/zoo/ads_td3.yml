# RL Zoo hyperparameters: TD3 with OT rewards + Automatic Discount Scheduling (ADS).
#   python -m rl_zoo3.train --algo td3 --env Reacher-v5 -conf examples/zoo/ads_td3.yml \
#       --gym-packages sb3_integration.zoo
# Demos first: python -m examples.zoo.reacher_demos --out demos/reacher-v5.npz
# Each key is explained in examples/zoo/README.md.
Reacher-v5:
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99            # the starting value only: ADSZooCallback sets model.gamma and the buffer's gamma
  learning_rate: !!float 1e-4
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"
  # The Zoo eval()s this key inside rl_zoo3.exp_manager, where a dotted name is not defined but importlib is.
  replay_buffer_class: importlib.import_module('sb3_integration.zoo').ADSZooReplayBuffer
  replay_buffer_kwargs:
    n_steps: 3           # n-step returns, as in the paper
  env_wrapper:
    - sb3_integration.zoo.ADSZooWrapper:
        demos: demos/reacher-v5.npz   # a DemoSet .npz, relative to the working directory
        metric: auto                  # euclidean on state vectors
  callback:
    - sb3_integration.zoo.ADSZooCallback:
        rule: reference  # k from deterministic ADS evaluations (authors' code); "paper": from training episodes
        alpha: 0.2
        lam: 0.9
        eval_freq: 10000
        n_eval_episodes: 10
        verbose: 1

