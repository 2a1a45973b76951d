"""Named baselines that need no training: the analytic law of the guidance observation
(:mod:`training.baselines.linear_guidance`)."""
