"""Generates ``ddp_baseline/_generated_light.py``: exact first and second derivatives of the
smoothed sunlit fraction of :mod:`orbit_env.shadow` and of the position of a state.

Run from the repository root::

    python -m ddp_baseline.codegen.generate_light

The sunlit fraction depends on the state only through the spacecraft's geocentric position
``s``, so its derivatives are generated in two parts that :mod:`ddp_baseline.model` chains:

* ``position_<elements>(x, out, G, Hs)``: ``s`` ``(3,)``, ``ds/dx`` ``(3, 6)`` and
  ``d^2 s/dx^2`` ``(3, 6, 6)`` for Keplerian and modified equinoctial states (a mirror of
  ``orbit_env.shadow.position_of_state``);
* ``sunlit_cylindrical(s, light, out, G, Hs)``: the smoothed cylindrical sunlit fraction
  ``out[0]``, its gradient ``G (3,)`` and Hessian ``Hs (3, 3)`` w.r.t. ``s``;
* for the conical model, in two parts (one expression of ``s`` is too large for sympy's
  common-subexpression pass): ``conical_geometry(s, light, out, G, Hs)``, the apparent radii
  ``a, b`` and the separation ``c`` with their Jacobian ``(3, 3)`` and Hessians ``(3, 3, 3)``
  w.r.t. ``s``, and ``conical_fraction(abc, w, out, G, Hs)``, the smoothed fraction as a
  function of ``(a, b, c)``.

Each mirrors ``orbit_env.shadow.sunlit_fraction`` with ``w > 0`` inside the band where it is
not saturated (the caller returns 0 or 1 and zero derivatives outside).

``tests/test_shadow.py`` checks the mirrors against orbit_env's functions and the
derivatives against finite differences.
"""

from __future__ import annotations

import pathlib

import sympy as sp

from .generate_derivatives import assignments

X = sp.symbols("x0:6", real=True)
S = sp.symbols("s0:3", real=True)
SUN = sp.symbols("q0:3", real=True)  # the Sun's geocentric position
W, RE, RS = sp.symbols("w re rs", positive=True)


def position_kepler():
    a, e, inc, raan, argp, nu = X
    r = a * (1 - e**2) / (1 + e * sp.cos(nu))
    th = argp + nu
    cO, sO, ct, st, ci = sp.cos(raan), sp.sin(raan), sp.cos(th), sp.sin(th), sp.cos(inc)
    return [r * (cO * ct - sO * st * ci), r * (sO * ct + cO * st * ci), r * st * sp.sin(inc)]


def position_mee():
    p, f, g, h, k, L = X
    cL, sL = sp.cos(L), sp.sin(L)
    r = p / (1 + f * cL + g * sL)
    s2 = 1 + h**2 + k**2
    al2 = h**2 - k**2
    return [r / s2 * (cL + al2 * cL + 2 * h * k * sL), r / s2 * (sL - al2 * sL + 2 * h * k * cL),
            2 * r / s2 * (h * sL - k * cL)]


def _log_cosh(u):
    return sp.log(sp.cosh(u))


def sunlit_cylindrical():
    r = sp.sqrt(sum(si**2 for si in S))
    q = sp.sqrt(sum(qi**2 for qi in SUN))
    b = sp.asin(RE / r)
    c = sp.acos(-sum(si * qi for si, qi in zip(S, SUN)) / (r * q))
    return (1 + sp.tanh((c - b) / W)) / 2


ABC = sp.symbols("q_a q_b q_c", positive=True)


def conical_geometry():
    """``(a, b, c)`` of the conical model as functions of the position ``s``."""
    r = sp.sqrt(sum(si**2 for si in S))
    d = [qi - si for qi, si in zip(SUN, S)]
    dd = sp.sqrt(sum(di**2 for di in d))
    return [sp.asin(RS / dd), sp.asin(RE / r), sp.acos(-sum(si * di for si, di in zip(S, d)) / (r * dd))]


def conical_fraction():
    """The smoothed conical fraction as a function of ``(a, b, c)``: orbit_env.shadow's
    two-segment form of ``disc_fraction`` at the softly clamped ``c_w``, on the branch where
    less than half the Sun is covered (the other branch has the same value)."""
    a, b, c = ABC
    wz = W / a
    z = (c - b) / a
    zw = wz / 2 * (_log_cosh((z + 1) / wz) - _log_cosh((z - 1) / wz))
    cw = b + a * zw
    x = (cw**2 + a**2 - b**2) / (2 * cw)
    y = sp.sqrt((a + b - cw) * (b + cw - a) / (2 * cw) * (a + x))
    ta, tb = sp.atan2(y, x), sp.atan2(y, cw - x)
    covered = a**2 * (ta - sp.sin(ta) * sp.cos(ta)) + b**2 * (tb - sp.sin(tb) * sp.cos(tb))
    return 1 - covered / (sp.pi * a**2)


def emit_derivatives(name, exprs, variables, args, unpack, scalar=False):
    """A numba function ``name(args, out, G, Hs)`` with the values ``out (m,)``, Jacobian
    ``G (m, n)`` and Hessians ``Hs (m, n, n)`` of ``exprs`` w.r.t. ``variables``; ``scalar``:
    one expression, ``G (n,)`` and ``Hs (n, n)``."""
    def at(k, *ij):
        return ", ".join(str(i) for i in (ij if scalar else (k, *ij)))

    outputs = []
    n = len(variables)
    for k, e in enumerate(exprs):
        outputs.append((f"out[{k}]", e))
        for i in range(n):
            g = sp.diff(e, variables[i])
            outputs.append((f"G[{at(k, i)}]", g))
            for j in range(i, n):
                outputs.append((f"Hs[{at(k, i, j)}]", sp.diff(g, variables[j])))
    repl, reduced = sp.cse([e for _, e in outputs], symbols=sp.numbered_symbols("c"), optimizations="basic")
    lines = ["@njit(cache=True, fastmath=False)", f"def {name}({args}, out, G, Hs):",
             f'    """Generated: values, first and second derivatives ({name})."""'] + [f"    {u}" for u in unpack]
    lines += assignments(repl, [(t, e) for (t, _), e in zip(outputs, reduced)])
    for k in range(len(exprs)):
        for i in range(n):
            for j in range(i + 1, n):
                lines.append(f"    Hs[{at(k, j, i)}] = Hs[{at(k, i, j)}]")
    print(f"{name}: {len(outputs)} outputs, {len(repl)} subexpressions")
    return "\n".join(lines) + "\n"


def output_path() -> pathlib.Path:
    """Where the generated module lives: ``ddp_baseline/_generated_light.py``."""
    return pathlib.Path(__file__).resolve().parents[1] / "_generated_light.py"


def main() -> None:
    header = '''"""GENERATED by ddp_baseline/codegen/generate_light.py -- do not edit by hand.

The position of a state with its first and second derivatives (``position_*``), and the
smoothed sunlit fraction of orbit_env.shadow with its gradient and Hessian w.r.t. the
position (``sunlit_*``).
"""
# fmt: off
# ruff: noqa
import math

from numba import njit

'''
    light = ["s0 = s[0]; s1 = s[1]; s2 = s[2]",
             "w = light[1]; re = light[2]; rs = light[3]; q0 = light[4]; q1 = light[5]; q2 = light[6]"]
    elements = ["x0 = x[0]; x1 = x[1]; x2 = x[2]; x3 = x[3]; x4 = x[4]; x5 = x[5]"]
    body = [emit_derivatives("position_kepler", position_kepler(), X, "x", elements),
            emit_derivatives("position_mee", position_mee(), X, "x", elements),
            emit_derivatives("sunlit_cylindrical", [sunlit_cylindrical()], S, "s, light", light, scalar=True),
            emit_derivatives("conical_geometry", conical_geometry(), S, "s, light", light),
            emit_derivatives("conical_fraction", [conical_fraction()], ABC, "abc, w",
                             ["q_a = abc[0]; q_b = abc[1]; q_c = abc[2]"], scalar=True)]
    out = output_path()
    out.write_text(header + "\n\n".join(body))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
