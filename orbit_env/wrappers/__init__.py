"""Wrappers of the orbit-raising environment: perturbations of the executed thrust and the
initial orbit (:mod:`.perturbation`). Reward shaping is :mod:`orbit_env.shaping`."""

from .perturbation import Perturbation, PerturbationWrapper, rotate_perpendicular

__all__ = ["Perturbation", "PerturbationWrapper", "rotate_perpendicular"]
