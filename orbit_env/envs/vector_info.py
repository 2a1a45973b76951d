"""Batched ``info`` dicts laid out as ``gymnasium.vector.SyncVectorEnv`` lays them out.

``SyncVectorEnv`` merges the sub-environments' info dicts key by key: each key holds an
array over the sub-environments (numbers and booleans in an array of their type, numpy
arrays stacked, anything else in an object array), zero (``0``, ``False``, ``None``) where a
sub-environment did not report the key, and a boolean mask ``"_" + key`` marking those that
did. A key nobody reported is absent. :func:`add_masked` writes one key that way.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def add_masked(info: dict[str, Any], key: str, values: np.ndarray, mask: np.ndarray,
               count: int | None = None, copy: bool = True) -> None:
    """Sets ``info[key]`` (``values`` where ``mask``, zero elsewhere) and ``info["_" + key]``.

    Args:
        info: The batched info dict, updated in place.
        key: The entry's name.
        values: Per-sub-environment values ``(N, ...)``; their dtype is the entry's dtype.
        mask: ``(N,)`` bool, the sub-environments that report ``key``. Nothing is written
            when no sub-environment reports it (``SyncVectorEnv`` has no such key then).
        count: ``mask``'s number of true entries, if known.
        copy: With ``False``, ``values`` itself is stored when every entry is reported.
    """
    count = int(np.count_nonzero(mask)) if count is None else count
    if count == 0:
        return
    if count == len(mask):
        out = values.copy() if copy else values
    else:
        out = np.full(values.shape, None, dtype=object) if values.dtype == object else np.zeros_like(values)
        out[mask] = values[mask]
    info[key] = out
    info["_" + key] = mask.copy()


def object_array(items: list[Any]) -> np.ndarray:
    """A 1-d object array of ``items`` (kept whole even if they are sequences)."""
    out = np.empty(len(items), dtype=object)
    for j, item in enumerate(items):
        out[j] = item
    return out
