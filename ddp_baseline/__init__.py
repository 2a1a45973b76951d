"""ddp_baseline: the paper's differential dynamic programming optimiser (issue 3).

It differentiates and rolls out :class:`orbit_env.StageMap`, the same discrete dynamics the
environment steps, so its controls replay exactly in the environment.
"""
