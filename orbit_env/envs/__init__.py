"""Gymnasium environments for low-thrust orbit raising."""

from .episode import DEFAULT_SUCCESS_TOLERANCE, ELEMENT_NAMES, EpisodeOptions
from .orbit_raising import OrbitRaisingEnv
from .vector import OrbitRaisingVectorEnv

__all__ = [
    "DEFAULT_SUCCESS_TOLERANCE",
    "ELEMENT_NAMES",
    "EpisodeOptions",
    "OrbitRaisingEnv",
    "OrbitRaisingVectorEnv",
]
