# rl-zoo3 hyperparameters for SAC on orbit_env/OrbitRaising-v0 (the values of the packaged
# training/configs/sac_scratch.toml: one env, VecNormalize on observations and rewards).
#   python -m rl_zoo3.train --algo sac --env orbit_env/OrbitRaising-v0 \
#       --gym-packages orbit_env -conf training/zoo/sac.yml
orbit_env/OrbitRaising-v0:
  n_timesteps: 200000
  policy: MlpPolicy
  n_envs: 1
  normalize: true
  learning_rate: 0.0003
  buffer_size: 200000
  batch_size: 256
  gamma: 0.999
  learning_starts: 5000
  train_freq: 4
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"
