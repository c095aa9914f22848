# RL Zoo hyperparameters: TD3 + OT + ADS on a Meta-World task set up like the ADS reference code
# (ads_wrappers.envs.make_metaworld_env: action repeat 2, the task's episode length, info["success"]).
#   ads-demos --task reach-v3 --num-demos 10 --out demos/reach-v3-state.npz
#   python -m rl_zoo3.train --algo td3 --env ADS/MetaWorld-v0 -conf examples/zoo/ads_td3_metaworld.yml \
#       --gym-packages sb3_integration.zoo --eval-env-kwargs task:"'reach-v3'" obs_type:"'state'"
# (the Zoo 2.9.2 gives the YAML's env_kwargs to its training envs only; its EvalCallback env needs
# --eval-env-kwargs; ADS's own evaluation env is rebuilt from the training env's spec and needs nothing)
# The env id ADS/MetaWorld-v0 is registered by importing sb3_integration.zoo (--gym-packages); the task
# and its settings are env_kwargs (those of make_metaworld_env; keep them equal to the demos' settings).
ADS/MetaWorld-v0:
  env_kwargs:
    task: reach-v3
    obs_type: state
  n_timesteps: !!float 5e5
  policy: MlpPolicy
  learning_starts: 4000
  batch_size: 256
  gamma: 0.99
  learning_rate: !!float 1e-4
  noise_type: normal
  noise_std: 0.2
  policy_kwargs: "dict(net_arch=[256, 256])"
  replay_buffer_class: importlib.import_module('sb3_integration.zoo').ADSZooReplayBuffer
  replay_buffer_kwargs:
    n_steps: 3
  env_wrapper:
    - sb3_integration.zoo.ADSZooWrapper:
        demos: demos/reach-v3-state.npz
  callback:
    - sb3_integration.zoo.ADSZooCallback:
        rule: reference
        alpha: 0.2
        lam: 0.9
        eval_freq: 10000     # agent steps (20k env frames at action repeat 2)
        n_eval_episodes: 10
        frames_per_step: 2   # the action repeat, for schedules counted in frames
        verbose: 1
