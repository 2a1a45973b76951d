"""Reinforcement learning: configurations (:mod:`.config`), the training run (:mod:`.train`), the
SB3 batched vector env (:mod:`.vec_env`), the guidance actor (:mod:`.guidance_policy`), the
residual-on-DDP wrapper (:mod:`.residual`), Ray RLlib (:mod:`.rllib`) and the shipped models by
name (:mod:`.packaged`)."""
