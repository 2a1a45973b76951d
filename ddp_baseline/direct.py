"""An independent direct transcription of the *same* discrete problem (CasADi + IPOPT).

Optional (``pip install orbit-raising[benchmark]``): used by ``benchmarks/ddp_speed.py`` to
cross-check the DDP optimum. Multiple shooting over the very stage map of orbit_env: the
RHS comes from the symbolic mirror of :mod:`ddp_baseline.codegen.generate_derivatives`
(tested equal to orbit_env's), integrated by the same ``n_substeps`` RK4 steps per stage.

``min w sum |u_k|^2  s.t.  x_{k+1} = F(x_k, u_k), x_0 fixed, x_N[idx] = target[idx],
|u_k|^2 <= u_max^2``, exact Hessian, IPOPT's defaults otherwise. The propellant problem
(``cost="propellant"``, a :meth:`~ddp_baseline.model.Problem.propellant` problem of smoothing
``d``) has a slack per stage instead of the norm: ``min w sum s_k  s.t.  |u_k|^2 + d^2 <= (s_k
+ d)^2, 0 <= s_k <= l_d(u_max)`` and the same dynamics and terminal constraints, that is ``s_k
>= l_d(u_k) = sqrt(|u_k|^2 + d^2) - d``: the DDP's smoothed problem exactly (``d -> 0``: ``min
w sum |u_k|``), written so that the constraint's gradient does not vanish at ``u_k = s_k = 0``
(the plain ``|u_k| <= s_k`` is degenerate there, which slows IPOPT down).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .model import Problem


@dataclass(frozen=True)
class DirectResult:
    controls: np.ndarray  # (N, 3) adimensional
    cost: float  # adimensional J
    wall_s: float
    iterations: int
    status: str


def _casadi_rhs(elements: str, frame: str, j2c: float, cmass: float):
    import casadi as ca
    import sympy as sp

    from .codegen import generate_derivatives as g

    exprs = (g.rhs_mee_sym if elements == "mee" else g.rhs_kepler_sym)(frame)
    x = ca.SX.sym("x", 7)
    u = ca.SX.sym("u", 3)
    fn = sp.lambdify(
        (list(g.X), list(g.U), g.J2C), exprs,
        modules=[{"sin": ca.sin, "cos": ca.cos, "sqrt": ca.sqrt}, "math"],
    )
    rows = fn([x[i] for i in range(7)], [u[i] for i in range(3)], j2c)
    rows.append(-cmass * ca.sqrt(ca.sumsqr(u)))
    return ca.Function("rhs", [x, u], [ca.vertcat(*rows)])


_CASADI_MATH = {"sin": "sin", "cos": "cos", "sqrt": "sqrt", "asin": "asin", "acos": "acos", "atan2": "atan2",
                "log": "log", "cosh": "cosh", "tanh": "tanh"}


def _casadi_sunlit(elements: str, model: int):
    """``nu(x, light)``: the smoothed sunlit fraction of :mod:`orbit_env.shadow` in CasADi, built
    from the symbolic mirror of :mod:`ddp_baseline.codegen.generate_light` (with the same
    saturation of the conical switch as orbit_env's)."""
    import casadi as ca
    import sympy as sp

    from orbit_env.shadow import SATURATION_WIDTHS, SHADOW_CYLINDRICAL

    from .codegen import generate_light as g

    modules = [{k: getattr(ca, v) for k, v in _CASADI_MATH.items()}, "math"]
    x = ca.SX.sym("x", 7)
    light = ca.SX.sym("light", 7)
    position = sp.lambdify(list(g.X), g.position_mee() if elements == "mee" else g.position_kepler(),
                           modules=modules)
    s = position(*[x[i] for i in range(6)])
    params = (light[1], light[2], light[3], light[4], light[5], light[6])
    symbols = (g.W, g.RE, g.RS, *g.SUN)
    if model == SHADOW_CYLINDRICAL:
        nu = sp.lambdify((*g.S, *symbols), g.sunlit_cylindrical(), modules=modules)(*s, *params)
    else:
        a, b, c = sp.lambdify((*g.S, *symbols), g.conical_geometry(), modules=modules)(*s, *params)
        fraction = sp.lambdify((*g.ABC, g.W), g.conical_fraction(), modules=modules)(a, b, c, light[1])
        z, wz = (c - b) / a, light[1] / a
        nu = ca.if_else(z >= 1 + SATURATION_WIDTHS * wz, 1.0,
                        ca.if_else(z <= -1 - SATURATION_WIDTHS * wz, 0.0, fraction))
    return ca.Function("nu", [x, light], [nu])


def _stage_function(sm):
    """``F(x, u, light, dt)``: the stage map of ``sm`` (its ``n_substeps`` RK4 steps) over a
    stage of length ``dt``, a CasADi function; with a shadow the thrust in each evaluation is
    scaled by the smoothed sunlit fraction under the stage's light row."""
    import casadi as ca

    rhs = _casadi_rhs(sm.elements, sm.frame, sm.j2_coefficient, sm.mass_flow)
    lit = sm.has_shadow
    nu = _casadi_sunlit(sm.elements, int(sm.light[0, 0])) if lit else None
    x = ca.SX.sym("x", 7)
    u = ca.SX.sym("u", 3)
    light = ca.SX.sym("light", 7)
    dt = ca.SX.sym("dt")

    def f(y):
        if not lit:
            return rhs(y, u)
        # the mass row as nu |u| (= |nu u|, nu >= 0), whose derivative stays finite where nu = 0
        fraction = nu(y, light)
        return ca.vertcat(rhs(y, u * fraction)[:6], -sm.mass_flow * fraction * ca.sqrt(ca.sumsqr(u)))

    h = dt / sm.n_substeps
    y = x
    for _ in range(sm.n_substeps):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [x, u, light, dt], [y])


def solve_direct(problem: Problem, controls: np.ndarray, max_iter: int = 200,
                 print_level: int = 0, cost: str = "energy", ipopt_options: dict | None = None) -> DirectResult:
    """Solves ``problem`` by IPOPT from ``controls`` (adimensional ``(N, 3)``). With a shadow the
    thrust in each RK4 evaluation is scaled by the smoothed sunlit fraction under the stage's
    light row, as in orbit_env's stage map. ``cost``: ``"energy"`` (``w sum |u_k|^2``) or
    ``"propellant"`` (``w sum |u_k|``, slack form of the module doc; needs a finite bound);
    :attr:`DirectResult.cost` is that ``J``. ``ipopt_options``: more IPOPT options (names
    without the ``ipopt.`` prefix)."""
    import casadi as ca

    if cost not in ("energy", "propellant"):
        raise ValueError(f"cost must be 'energy' or 'propellant', got {cost!r}")
    if cost == "propellant" and not np.isfinite(problem.u_max):
        raise ValueError("the propellant problem needs a finite thrust bound u_max")

    sm = problem.stage_map
    stage = _stage_function(sm)
    n = problem.n_stages
    X = ca.MX.sym("X", 7, n)  # x_1 .. x_N
    U = ca.MX.sym("U", 3, n)
    x_start = ca.horzcat(ca.DM(problem.x0), X[:, :-1])
    defects = stage.map(n)(x_start, U, ca.DM(sm.light[:n].T), ca.DM.ones(1, n) * sm.dt) - X
    idx = list(problem.idx)
    g = [ca.vec(defects), X[idx, -1] - ca.DM(problem.target[idx])]
    lbg = [np.zeros(7 * n), np.zeros(len(idx))]
    ubg = [np.zeros(7 * n), np.zeros(len(idx))]
    variables = [ca.vec(X), ca.vec(U)]
    lbx = [np.full(7 * n, -np.inf), np.full(3 * n, -np.inf)]
    ubx = [np.full(7 * n, np.inf), np.full(3 * n, np.inf)]
    if cost == "propellant":
        # l_d(u_k) <= s_k <= l_d(u_max): |u_k|^2 + d^2 <= (s_k + d)^2, i.e. |u_k|^2 - s_k^2 - 2 d s_k <= 0
        d = problem.smoothing
        S = ca.MX.sym("S", n)
        variables.append(S)
        lbx.append(np.zeros(n))
        ubx.append(np.full(n, problem.u_max**2 / (math.hypot(problem.u_max, d) + d)))
        g.append((ca.sum1(U**2).T - S**2 - 2.0 * d * S) / problem.u_max**2)  # relative to the bound
        lbg.append(np.full(n, -np.inf))
        ubg.append(np.zeros(n))
        J = problem.weight * ca.sum1(S)
    else:
        if np.isfinite(problem.u_max):
            g.append(ca.sum1(U**2).T)
            lbg.append(np.full(n, -np.inf))
            ubg.append(np.full(n, problem.u_max**2))
        J = problem.weight * ca.sumsqr(U)
    w = ca.vertcat(*variables)
    nlp = {"x": w, "f": J, "g": ca.vertcat(*g)}
    solver = ca.nlpsol("ipopt", "ipopt", nlp, {
        "ipopt.print_level": print_level, "print_time": False, "ipopt.max_iter": max_iter,
        "ipopt.tol": 1e-10, "ipopt.constr_viol_tol": 1e-10,
        **{f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()},
    })
    xs0 = problem.rollout(controls)
    w0 = [xs0[1:].T.ravel(order="F"), np.asarray(controls).T.ravel(order="F")]
    if cost == "propellant":
        squares = np.sum(np.square(controls), axis=1)
        w0.append(squares / (np.sqrt(squares + problem.smoothing**2) + problem.smoothing))
    t0 = time.perf_counter()
    sol = solver(x0=np.concatenate(w0), lbx=np.concatenate(lbx), ubx=np.concatenate(ubx),
                 lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    wall = time.perf_counter() - t0
    stats = solver.stats()
    wv = np.asarray(sol["x"]).ravel()
    Uv = wv[7 * n:10 * n].reshape(n, 3)
    return DirectResult(Uv, float(sol["f"]), wall, int(stats.get("iter_count", -1)),
                        str(stats.get("return_status", "")))


def solve_direct_min_time(problem: Problem, controls: np.ndarray, max_iter: int = 500,
                          print_level: int = 0) -> DirectResult:
    """The minimum-time problem on the stage map of ``problem`` by IPOPT, with a free final
    time: ``min T  s.t.  x_{k+1} = F(x_k, u_k; T / N), x_0 fixed, x_N[idx] = target[idx]``,
    the ``N`` stages of equal length ``T / N`` (as the fixed-time solves of
    :func:`ddp_baseline.minimum_time` space them) and the thrust at its bound, ``u_k = u_max
    (cos a_k cos b_k, sin a_k cos b_k, sin b_k)`` (a minimum-time transfer never throttles:
    the thrust's magnitude enters the Hamiltonian linearly with a coefficient
    ``-|lambda_v B| <= 0``). Started from the directions of ``controls`` (adimensional
    ``(N, 3)``) at the problem's own time of flight. :attr:`DirectResult.cost` is the minimum
    ``T`` [s], :attr:`DirectResult.controls` the thrust. A shadow is refused: its light rows
    are tied to the fixed stage times."""
    import casadi as ca

    sm = problem.stage_map
    if sm.has_shadow:
        raise ValueError("the free-final-time transcription needs a scenario without a shadow")
    if not np.isfinite(problem.u_max):
        raise ValueError("the minimum-time problem needs a finite thrust bound u_max")
    stage = _stage_function(sm)
    n = problem.n_stages
    X = ca.MX.sym("X", 7, n)
    A = ca.MX.sym("A", 2, n)  # in-plane angle from the first axis, out-of-plane angle
    ratio = ca.MX.sym("ratio")  # T over the problem's own time of flight
    U = problem.u_max * ca.vertcat(ca.cos(A[0, :]) * ca.cos(A[1, :]), ca.sin(A[0, :]) * ca.cos(A[1, :]),
                                   ca.sin(A[1, :]))
    x_start = ca.horzcat(ca.DM(problem.x0), X[:, :-1])
    defects = stage.map(n)(x_start, U, ca.DM(sm.light[:n].T), ca.repmat(ratio * sm.dt, 1, n)) - X
    idx = list(problem.idx)
    g = ca.vertcat(ca.vec(defects), X[idx, -1] - ca.DM(problem.target[idx]))
    w = ca.vertcat(ca.vec(X), ca.vec(A), ratio)
    solver = ca.nlpsol("ipopt", "ipopt", {"x": w, "f": ratio, "g": g}, {
        "ipopt.print_level": print_level, "print_time": False, "ipopt.max_iter": max_iter,
        "ipopt.tol": 1e-10, "ipopt.constr_viol_tol": 1e-10,
    })
    controls = np.asarray(controls, dtype=float)
    angles = np.stack([np.arctan2(controls[:, 1], controls[:, 0]),
                       np.arctan2(controls[:, 2], np.hypot(controls[:, 0], controls[:, 1]))])
    full = problem.u_max * np.stack([np.cos(angles[0]) * np.cos(angles[1]), np.sin(angles[0]) * np.cos(angles[1]),
                                     np.sin(angles[1])], axis=1)
    xs0 = problem.rollout(full)
    w0 = np.concatenate([xs0[1:].T.ravel(order="F"), angles.ravel(order="F"), [1.0]])
    lbx = np.concatenate([np.full(9 * n, -np.inf), [0.05]])
    ubx = np.concatenate([np.full(9 * n, np.inf), [20.0]])
    t0 = time.perf_counter()
    sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=np.zeros(7 * n + len(idx)), ubg=np.zeros(7 * n + len(idx)))
    wall = time.perf_counter() - t0
    stats = solver.stats()
    wv = np.asarray(sol["x"]).ravel()
    a = wv[7 * n:9 * n].reshape(n, 2).T
    thrust = problem.u_max * np.stack([np.cos(a[0]) * np.cos(a[1]), np.sin(a[0]) * np.cos(a[1]), np.sin(a[1])],
                                      axis=1)
    tof_s = float(wv[-1]) * n * sm.dt * sm.reference.time_s
    return DirectResult(thrust, tof_s, wall, int(stats.get("iter_count", -1)), str(stats.get("return_status", "")))
