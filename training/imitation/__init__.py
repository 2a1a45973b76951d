"""Imitation of the DDP: behaviour cloning (:mod:`.bc`), DAgger (:mod:`.dagger`) and the batched
rollouts they label (:mod:`.rollout`)."""
