"""The SB3 batched vector env, re-exported where the README has always shown it: the module is
:mod:`training.rl.vec_env`."""

from training.rl.vec_env import BatchedVecEnv

__all__ = ["BatchedVecEnv"]
