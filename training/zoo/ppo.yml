# rl-zoo3 hyperparameters for PPO on orbit_env/OrbitRaising-v0 (the values of the packaged
# training/configs/ppo_scratch.toml: 4 envs, one 600-stage episode per env per rollout,
# VecNormalize on observations and rewards).
#   python -m rl_zoo3.train --algo ppo --env orbit_env/OrbitRaising-v0 \
#       --gym-packages orbit_env -conf training/zoo/ppo.yml
orbit_env/OrbitRaising-v0:
  n_timesteps: 500000
  policy: MlpPolicy
  n_envs: 4
  normalize: true
  learning_rate: 0.0003
  n_steps: 600
  batch_size: 600
  n_epochs: 10
  gamma: 0.999
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-0.5)"
