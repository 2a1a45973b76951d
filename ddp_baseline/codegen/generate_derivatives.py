"""Generates ``ddp_baseline/_generated_rhs.py``: exact first and second derivatives of the
continuous adimensional Gauss equations of :mod:`orbit_env.dynamics`.

Run from the repository root::

    python -m ddp_baseline.codegen.generate_derivatives

The symbolic expressions here are a line-by-line *mirror* of ``orbit_env.dynamics.rhs_kepler``
and ``rhs_mee`` (thrust/m in TNH or RTN, J2 through its RTN acceleration rotated by the
flight-path angle). ``tests/test_ddp_derivatives.py`` checks numerically that the mirror
equals orbit_env's RHS, so a change there that is not mirrored here fails the tests.

For every (element set, frame) the module holds two numba functions that fill, for the six
orbital rows (the mass row ``-c |u|`` is handled by hand in :mod:`ddp_baseline.model`):

* ``derivs_<elements>_<frame>(x, u, j2c, F, J, H)``: ``F (6,)``, the right-hand side;
  ``J (6, 10)``, its Jacobian w.r.t. ``z = (x_0..x_6, u_0..u_2)``; ``H (6, 10, 10)``, its
  Hessian (symmetric; both triangles are written);
* ``jacobian_<elements>_<frame>(x, u, j2c, F, J)``: ``F`` and ``J`` alone, for the
  first-order (Gauss-Newton) derivative pass, which would otherwise pay for the Hessian's
  subexpressions (most of the full function's work) and discard them. It is the full
  function with the Hessian's outputs and the subexpressions only they use left out, so
  both give the same ``F`` and ``J`` bit for bit.
"""

from __future__ import annotations

import pathlib
import time

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

X = sp.symbols("x0:7", real=True)
U = sp.symbols("u0:3", real=True)
J2C = sp.Symbol("j2c", real=True)
Z = list(X) + list(U)


def _j2_rtn(r, si, ci, sth, cth, j2c):
    k = j2c / r**4
    ar = -sp.Rational(3, 2) * k * (1 - 3 * si**2 * sth**2)
    ath = -3 * k * si**2 * sth * cth
    ah = -3 * k * si * ci * sth
    return ar, ath, ah


def _rtn_to_tnh(ur, uth, uh, cg, sg):
    return sg * ur + cg * uth, -cg * ur + sg * uth, uh


def _tnh_to_rtn(ut, un, uh, cg, sg):
    return sg * ut - cg * un, cg * ut + sg * un, uh


def rhs_kepler_sym(frame: str):
    a, e, inc, _raan, argp, nu, m = X
    cnu, snu = sp.cos(nu), sp.sin(nu)
    p = a * (1 - e**2)
    r = p / (1 + e * cnu)
    hmom = sp.sqrt(p)
    v = sp.sqrt(2 / r - 1 / a)
    theta = argp + nu
    sth, cth = sp.sin(theta), sp.cos(theta)
    si, ci = sp.sin(inc), sp.cos(inc)
    c = 1 + e * cnu
    s = e * snu
    n = sp.sqrt(c**2 + s**2)
    cg, sg = c / n, s / n
    if frame == "tnh":
        at, an, ah = U[0] / m, U[1] / m, U[2] / m
    else:
        at, an, ah = _rtn_to_tnh(U[0] / m, U[1] / m, U[2] / m, cg, sg)
    jr, jth, jh = _j2_rtn(r, si, ci, sth, cth, J2C)
    jt, jn, jh = _rtn_to_tnh(jr, jth, jh, cg, sg)
    at, an, ah = at + jt, an + jn, ah + jh
    r_over_a = r / a
    in_plane = 2 * snu * at + (2 * e + r_over_a * cnu) * an
    return [
        2 * a**2 * v * at,
        (2 * (e + cnu) * at - r_over_a * snu * an) / v,
        r * cth * ah / hmom,
        r * sth * ah / (hmom * si),
        in_plane / (e * v) - r * sth * ci * ah / (hmom * si),
        hmom / r**2 - in_plane / (e * v),
    ]


def rhs_mee_sym(frame: str):
    p, f, g, h, k, L, m = X
    cL, sL = sp.cos(L), sp.sin(L)
    w = 1 + f * cL + g * sL
    s2 = 1 + h**2 + k**2
    sqp = sp.sqrt(p)
    if frame == "rtn":
        ar, ath, ah = U[0] / m, U[1] / m, U[2] / m
    else:
        vr = f * sL - g * cL
        vt = 1 + f * cL + g * sL
        vn = sp.sqrt(vr**2 + vt**2)
        ar, ath, ah = _tnh_to_rtn(U[0] / m, U[1] / m, U[2] / m, vt / vn, vr / vn)
    hk = h * sL - k * cL
    r = p / w
    si_sth = 2 * hk / s2
    si_cth = 2 * (h * cL + k * sL) / s2
    ci = (1 - h**2 - k**2) / s2
    kk = J2C / r**4
    ar = ar - sp.Rational(3, 2) * kk * (1 - 3 * si_sth**2)
    ath = ath - 3 * kk * si_sth * si_cth
    ah = ah - 3 * kk * ci * si_sth
    return [
        2 * p * sqp * ath / w,
        sqp * (ar * sL + ((w + 1) * cL + f) * ath / w - hk * g * ah / w),
        sqp * (-ar * cL + ((w + 1) * sL + g) * ath / w + hk * f * ah / w),
        sqp * s2 * cL * ah / (2 * w),
        sqp * s2 * sL * ah / (2 * w),
        w**2 / (p * sqp) + sqp * hk * ah / w,
    ]


def _expansion(exprs):
    """The RHS, Jacobian and Hessian of ``exprs`` after one common-subexpression pass:
    ``(outputs, repl, reduced, hess_pairs)``: the ``(target, expr)`` outputs, the shared
    subexpressions, the outputs in terms of them, and the ``(i, j, l)``, ``j < l``, Hessian
    entries to mirror."""
    outputs = []  # (target string, expr)
    for i, fi in enumerate(exprs):
        outputs.append((f"F[{i}]", fi))
    jac = [[sp.diff(fi, zj) for zj in Z] for fi in exprs]
    for i in range(len(exprs)):
        for j in range(10):
            if jac[i][j] != 0:
                outputs.append((f"J[{i}, {j}]", jac[i][j]))
    hess_pairs = []
    for i in range(len(exprs)):
        for j in range(10):
            if jac[i][j] == 0:
                continue
            for l in range(j, 10):
                d = sp.diff(jac[i][j], Z[l])
                if d != 0:
                    outputs.append((f"H[{i}, {j}, {l}]", d))
                    if l != j:
                        hess_pairs.append((i, j, l))
    repl, reduced = sp.cse(
        [e for _, e in outputs], symbols=sp.numbered_symbols("c"), optimizations="basic"
    )
    return outputs, repl, reduced, hess_pairs


class _Printer(PythonCodePrinter):
    """Python code with half-integer powers ``b**(n/2)`` (``|n| > 1``) as ``sqrt(b)**n``:
    numba calls ``pow()`` for a fractional exponent (without fast-math LLVM may not rewrite
    it), but unrolls an integer one into multiplications."""

    def _print_Pow(self, expr, rational=False):
        base, exp = expr.as_base_exp()
        if exp.is_Rational and exp.q == 2 and abs(exp.p) > 1:
            return f"math.sqrt({self._print(base)})**({exp.p})"
        return super()._print_Pow(expr, rational=rational)


def assignments(repl, outputs) -> list[str]:
    """The body lines of a generated function: the common subexpressions ``repl``, then the
    ``(target, expr)`` outputs, as Python."""
    printer = _Printer({"fully_qualified_modules": True}).doprint
    return ([f"    {sym} = {printer(expr)}" for sym, expr in repl]
            + [f"    {target} = {printer(expr)}" for target, expr in outputs])


def _emit(name: str, expansion, hessian: bool = True) -> str:
    """The numba function ``name`` of an :func:`_expansion`.

    ``hessian=False`` keeps the ``F`` and ``J`` outputs and only the subexpressions they
    need: the very same expressions as the full function's, so its values are bit for bit
    the full function's ``F`` and ``J``.
    """
    outputs, repl, reduced, hess_pairs = expansion
    kept = [(t, e) for (t, _), e in zip(outputs, reduced) if hessian or not t.startswith("H")]
    if not hessian:
        needed = set().union(*(e.free_symbols for _, e in kept))
        used = []
        for sym, expr in reversed(repl):  # each subexpression uses only earlier ones
            if sym in needed:
                used.append((sym, expr))
                needed |= expr.free_symbols
        repl = used[::-1]
        hess_pairs = []
    what, args = ("RHS, Jacobian and Hessian", "F, J, H") if hessian else ("RHS and Jacobian", "F, J")
    lines = [
        "@njit(cache=True, fastmath=False)",
        f"def {name}(x, u, j2c, {args}):",
        f'    """Generated: {what} of the 6 orbital rows ({name})."""',
        "    x0 = x[0]; x1 = x[1]; x2 = x[2]; x3 = x[3]; x4 = x[4]; x5 = x[5]; x6 = x[6]",
        "    u0 = u[0]; u1 = u[1]; u2 = u[2]",
        "    J[:, :] = 0.0",
    ]
    if hessian:
        lines.append("    H[:, :, :] = 0.0")
    lines += assignments(repl, kept)
    for i, j, l in hess_pairs:
        lines.append(f"    H[{i}, {l}, {j}] = H[{i}, {j}, {l}]")
    print(f"{name}: {len(kept)} outputs, {len(repl)} subexpressions")
    return "\n".join(lines) + "\n"


def output_path() -> pathlib.Path:
    """Where the generated module lives: ``ddp_baseline/_generated_rhs.py``."""
    return pathlib.Path(__file__).resolve().parents[1] / "_generated_rhs.py"


def main() -> None:
    header = '''"""GENERATED by ddp_baseline/codegen/generate_derivatives.py -- do not edit by hand.

Exact RHS, Jacobian (w.r.t. z = (x, u), 10 columns) and Hessian of the six orbital rows of
the adimensional Gauss equations of orbit_env.dynamics, for each element set and frame
(``derivs_*``), and the RHS and Jacobian alone (``jacobian_*``, the same numbers).
"""
# fmt: off
# ruff: noqa
import math

from numba import njit

'''
    body = []
    for elements, fn in (("kepler", rhs_kepler_sym), ("mee", rhs_mee_sym)):
        for frame in ("tnh", "rtn"):
            t0 = time.time()
            expansion = _expansion(fn(frame))
            body.append(_emit(f"derivs_{elements}_{frame}", expansion))
            body.append(_emit(f"jacobian_{elements}_{frame}", expansion, hessian=False))
            print(f"  {elements}/{frame}: {time.time() - t0:.1f} s")
    out = output_path()
    out.write_text(header + "\n\n".join(body))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
