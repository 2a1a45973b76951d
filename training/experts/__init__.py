"""The DDP as an expert: its solutions played as policies, open or closed loop (:mod:`.ddp_policy`),
stacked for vectorised neighbouring-optimal labels (:mod:`.bank`), as an SB3 policy
(:mod:`.sb3_expert`), and re-solved on a receding horizon (:mod:`.mpc`, the baseline ``ddp-mpc``)."""
