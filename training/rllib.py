"""Ray RLlib configurations, re-exported where the README has always shown them: the module is
:mod:`training.rl.rllib`."""

from training.rl.rllib import load_checkpoint_agent, ppo_config, sac_config

__all__ = ["load_checkpoint_agent", "ppo_config", "sac_config"]
