"""How the scorer loads the named baselines of this package (:mod:`training.evaluation.loaders`)."""

from __future__ import annotations

from training.evaluation.loaders import PolicyLoader, register_loader

from .linear_guidance import NAME, LinearGuidancePolicy

#: The names of the law, and whether each flies a rendezvous.
_NAMES = {NAME: True, f"{NAME}-slow": False}

register_loader(PolicyLoader(
    name=NAME,
    recognises=lambda spec: spec in _NAMES,
    load=lambda spec: LinearGuidancePolicy(rendezvous=_NAMES[spec]),
    describe=lambda: f"{NAME!r} (the guidance observation's analytic law; '{NAME}-slow' without rendezvous)",
))
