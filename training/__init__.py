"""training: Stable-Baselines3 agents on the orbit-raising environment, scored against the DDP
cost, the scripts that generate DDP reference sets, and a standalone guidance policy trained
from the optimiser by DAgger."""
