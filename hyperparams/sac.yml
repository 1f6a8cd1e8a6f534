# SAC of the RL benchmark (scripts/bench_rl.py; methods sac, sac_shield, sac_shield_penalty), rl-zoo3 style:
# one entry per env id. SAC trains on one env (n_envs: 1) and, under the shield, stores the applied action
# (agents.rl.store_applied_actions). bench_rl reads n_timesteps, n_envs (1), normalize and
# intervention_penalty (as in ppo.yml) and passes every other key to stable_baselines3.SAC.
# 64x64 networks and one gradient step per two env steps keep a step at ~2.5 ms on one core (a 256x256
# SAC step took 12 ms there). Budgets are proposals (not yet run).
safe_envs/ACC-v2:
  n_timesteps: 200000
  n_envs: 1
  normalize: false
  policy: MlpPolicy
  learning_starts: 1000
  train_freq: 2
  gradient_steps: 1
  gamma: 0.99
  policy_kwargs: {net_arch: [64, 64]}
  intervention_penalty: 1.0
safe_envs/ActiveSuspension-v2:
  n_timesteps: 300000
  n_envs: 1
  normalize: false
  policy: MlpPolicy
  learning_starts: 1000
  train_freq: 2
  gradient_steps: 1
  gamma: 0.99
  policy_kwargs: {net_arch: [64, 64]}
  intervention_penalty: 0.3
safe_envs/QuadrotorVIO-v2:
  n_timesteps: 500000
  n_envs: 1
  normalize: false
  policy: MlpPolicy
  learning_starts: 2000
  train_freq: 2
  gradient_steps: 1
  gamma: 0.995
  policy_kwargs: {net_arch: [64, 64]}
  intervention_penalty: 1.0
safe_envs/TractorTrailerCourse-v2:
  n_timesteps: 200000
  n_envs: 1
  normalize: false
  policy: MlpPolicy
  learning_starts: 1000
  train_freq: 2
  gradient_steps: 1
  gamma: 0.99
  policy_kwargs: {net_arch: [64, 64]}
  intervention_penalty: 1.0
