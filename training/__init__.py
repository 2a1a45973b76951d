"""training: Stable-Baselines3 agents on the orbit-raising environment, scored against the DDP
cost, and the scripts that generate DDP reference sets (issue 4)."""
