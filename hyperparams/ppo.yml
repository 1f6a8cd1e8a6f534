# PPO of the RL benchmark (scripts/bench_rl.py; methods ppo, ppo_shield, ppo_shield_penalty), in the style of
# rl-zoo3's hyperparameter files: one entry per env id. bench_rl reads
#   n_timesteps   training env steps per run (all sub-envs together)
#   n_envs        sub-envs of the natively batched env (agents.sb3.make_sb3_vec_env)
#   normalize     VecNormalize on observations and rewards (rl-zoo3's `normalize: true`)
#   intervention_penalty  reward penalty per unit of ||applied - requested|| (normalised action units) of
#                 the *_penalty method: about one step's reward scale of the env, larger where the
#                 penalty sweep on development seeds (docs/rl_benchmark.md, pilots) showed that the
#                 policy with the shield removed still violates at that scale
# and passes every other key to stable_baselines3.PPO (policy_kwargs as a YAML mapping, not a string).
# Budgets: what lets four PPO methods x five seeds x four envs fit in ~3 h on 2 cores at the measured
# throughput (python -m scripts.bench_rl --plan; docs/rl_benchmark.md); a rollout is n_steps * n_envs steps.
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
  intervention_penalty: 10.0  # dev seeds: 1, 10, 15+ -> 5/5, 3/20 (s100001: 6/20), 0/20 violate unshielded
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
  intervention_penalty: 10.0  # dev seeds: 0.3, 3, 10 -> 3/5, 4/20, 0/20 violate unshielded (s100001: 20/20)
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
  intervention_penalty: 1.0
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
  intervention_penalty: 1.0
