"""Validators of user input: each returns the checked value or raises a ``ValueError`` that
names the field and what it must be. Strings (``"7000"``) and booleans are refused where a
number is expected: a number must be given as a number."""

from __future__ import annotations

import math
import numbers

import numpy as np


def is_real(value: object) -> bool:
    """Whether ``value`` is a real number: an int or float (Python or NumPy), not a bool or str."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def finite_float(name: str, value: object) -> float:
    """``float(value)``, or a ``ValueError`` naming ``name`` if it is not a finite real number.

    Strings (``"7000"``) and booleans are refused: a number must be given as a number.
    """
    if not is_real(value):
        raise ValueError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    out = float(value)  # type: ignore[arg-type]
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


def check_bool(name: str, value: object) -> bool:
    """``bool(value)``, or a ``ValueError`` naming ``name`` unless it is a bool (Python or NumPy)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a bool (True or False), got {value!r}")
    return bool(value)


def check_int(name: str, value: object, minimum: int) -> int:
    """``int(value)``, or a ``ValueError`` naming ``name`` unless it is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)
