"""The DDP as an expert: its solutions played as policies, open or closed loop (:mod:`.ddp_policy`),
stacked for vectorised neighbouring-optimal labels (:mod:`.bank`), and as an SB3 policy
(:mod:`.sb3_expert`)."""
