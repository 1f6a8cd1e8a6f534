# PPO-Lagrangian of the RL benchmark (scripts/bench_rl.py; method ppo_lag): agents.lagrangian.PPOLagrangian
# (Ray, Achiam and Amodei 2019) without a shield, on the same budgets, sub-envs and PPO settings as
# hyperparams/ppo.yml, plus
#   cost_limit     d, the allowed expected cost of an episode (cost = 1 on a step whose true state violates
#                  a barrier): 1 % of the episode's steps (Ray et al. allow 25 per 1000 steps)
#   lagrangian_lr  the multiplier's step size per rollout
# bench_rl reads n_timesteps, n_envs, normalize (as in ppo.yml); every other key goes to PPOLagrangian.
safe_envs/ACC-v2:                      # 1000-step episodes, reward in [-0.01, 1] per step (reward='follow')
  n_timesteps: 1000000
  n_envs: 32
  normalize: true
  policy: MlpPolicy
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64]}
  cost_limit: 10.0
  lagrangian_lr: 0.05
safe_envs/ActiveSuspension-v2:         # 600-step seeded bump rides, reward -0.006 (nominal) to -0.4 (random) per step
  n_timesteps: 1000000
  n_envs: 32
  normalize: true
  policy: MlpPolicy
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64]}
  cost_limit: 6.0
  lagrangian_lr: 0.05
safe_envs/QuadrotorVIO-v2:             # <= 2000-step flights, reward ~1 per step (m/s towards the goal, reward='rate')
  n_timesteps: 1000000
  n_envs: 64
  normalize: true
  policy: MlpPolicy
  n_steps: 256
  batch_size: 2048
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.995
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs: {net_arch: [128, 128]}
  cost_limit: 20.0
  lagrangian_lr: 0.05
safe_envs/TractorTrailerCourse-v2:     # ~350-step courses, reward ~1 per step on schedule
  n_timesteps: 300000
  n_envs: 32
  normalize: true
  policy: MlpPolicy
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64]}
  cost_limit: 3.5
  lagrangian_lr: 0.05
