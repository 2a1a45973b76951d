"""Compile-time variants of the stage-derivative kernels: only what a problem needs is compiled.

The generated second-order derivatives of the Gauss equations (:mod:`ddp_baseline._generated_rhs`)
are large: compiling one element set and frame takes tens of seconds, and the light path of the
shadow (:mod:`ddp_baseline._generated_light`) as long again. Chosen at run time by integer
codes inside compiled code, every variant would be compiled by the first solve of any problem.
Instead the kernels take a *variant*: an instance of one of the small named-tuple classes below,
whose **type** (one per element set, frame and shadow) selects the functions while numba types
the call (:func:`ddp_baseline.model.stage_rhs_derivatives` is an ``overload`` on it). A problem
thus compiles, and caches, its own variant alone; the classes are module attributes, so the
cache keys are the same from one process to the next.
"""

from __future__ import annotations

from collections import namedtuple

from orbit_env.dynamics import ELEMENT_CODES, FRAME_CODES

#: ``variant class -> (elements, frame, shadowed)``.
VARIANT_SPECS: dict[type, tuple[str, str, bool]] = {}
_BY_SPEC: dict[tuple[str, str, bool], type] = {}

for _elements in ELEMENT_CODES:
    for _frame in FRAME_CODES:
        for _shadowed in (False, True):
            _name = f"Derivatives_{_elements}_{_frame}" + ("_shadowed" if _shadowed else "")
            # one (unused) field: numba types an empty named tuple as a plain empty tuple
            _cls = namedtuple(_name, ["shadowed"])
            globals()[_name] = _cls
            VARIANT_SPECS[_cls] = (_elements, _frame, _shadowed)
            _BY_SPEC[(_elements, _frame, _shadowed)] = _cls


#: The variant of a backward sweep that never re-expands the stage map (its "global" branch is
#: then not compiled, nor the derivatives it would link): what a local sweep passes.
NoReexpansion = namedtuple("NoReexpansion", ["shadowed"])
NO_REEXPANSION = NoReexpansion(False)


def derivative_variant(elements: str, frame: str, shadowed: bool):
    """The variant instance of element set ``elements``, thrust frame ``frame`` and whether a
    shadow scales the thrust (``"mee"``/``"kepler"``, ``"tnh"``/``"rtn"``)."""
    try:
        cls = _BY_SPEC[(elements, frame, bool(shadowed))]
    except KeyError:
        raise ValueError(f"no derivative variant for elements={elements!r}, frame={frame!r}; allowed: "
                         f"elements in {sorted(ELEMENT_CODES)}, frame in {sorted(FRAME_CODES)}") from None
    return cls(bool(shadowed))


def variant_of_codes(elements: int, frame: int, shadowed: bool):
    """:func:`derivative_variant` from the kernels' integer codes."""
    names = {v: k for k, v in ELEMENT_CODES.items()}, {v: k for k, v in FRAME_CODES.items()}
    return derivative_variant(names[0][elements], names[1][frame], shadowed)
