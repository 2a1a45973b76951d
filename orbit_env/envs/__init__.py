"""Gymnasium environments for low-thrust orbit raising."""

from .episode import (
    DEFAULT_SUCCESS_TOLERANCE,
    ELEMENT_NAMES,
    EpisodeOptions,
    decode_observation,
)
from .orbit_raising import OrbitRaisingEnv
from .vector import OrbitRaisingVectorEnv

__all__ = [
    "DEFAULT_SUCCESS_TOLERANCE",
    "ELEMENT_NAMES",
    "EpisodeOptions",
    "decode_observation",
    "OrbitRaisingEnv",
    "OrbitRaisingVectorEnv",
]
