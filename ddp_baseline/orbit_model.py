"""The orbit model of the solver: a :class:`~ddp_baseline.model.Problem` (the stage map
of :class:`orbit_env.StageMap`, its exact derivatives, cost and terminal constraints) as the
:class:`~ddp_baseline.solver.StageModel` the solver works on."""

from __future__ import annotations

import numpy as np

from orbit_env.dynamics import element_code, frame_code
from orbit_env.propagate import first_unphysical

from .model import Problem, hessian_substeps, stage_derivatives, stage_variant
from .sweeps import forward_pass
from .variants import NO_REEXPANSION


class OrbitModel:
    """A :class:`~ddp_baseline.model.Problem` as the solver's :class:`~ddp_baseline.solver.StageModel`."""

    def __init__(self, problem: Problem):
        self.problem = problem
        sm = problem.stage_map
        self._args = (sm.dt, sm.n_substeps, element_code(sm.elements), frame_code(sm.frame),
                      sm.j2_coefficient, sm.mass_flow, np.ascontiguousarray(sm.light))
        self.weight = problem.weight
        self.smoothing = problem.smoothing
        self.u_max = problem.u_max

    def rollout(self, controls: np.ndarray) -> np.ndarray:
        return self.problem.rollout(controls)

    def unphysical(self, states: np.ndarray) -> str | None:
        """Why ``states`` leave the physical orbits (mass used up, through the Earth, not
        elliptic, non-finite: :func:`orbit_env.propagate.first_unphysical`), or None."""
        sm = self.problem.stage_map
        row, reason = first_unphysical(states, sm.elements, sm.reference.radius_earth)
        return None if row == len(states) else f"{reason} at stage {row - 1}"

    def global_args(self, glob: bool, states: np.ndarray) -> tuple:
        """Extra arguments of the backward sweep for the "global" variant."""
        # a local sweep gets the variant that links no derivatives (compiled only when used)
        return (glob, states) + self._args + (stage_variant(self.problem.stage_map) if glob else NO_REEXPANSION,)

    def derivatives(self, states, controls, second, hessian_step_rad=0.0):
        sm = self.problem.stage_map
        steps = hessian_substeps(sm, states, hessian_step_rad) if second else 0
        # the states are the solver's own rollout: x_next is not needed bit for bit
        d = stage_derivatives(sm, states, controls, second, hessian_substeps=steps, exact_x_next=False)
        return d.fz, (d.fzz if second else np.empty((1, 1, 1, 1)))

    def forward(self, xbar, ubar, alpha, beta, gamma, db, eps):
        xs = np.empty_like(xbar)
        us = np.empty_like(ubar)
        code, _, _ = forward_pass(
            self.problem.x0, xbar, ubar, alpha, beta, gamma, db, eps, self.u_max, *self._args, xs, us
        )
        return code, xs, us

    def cost(self, controls):
        return self.problem.cost(controls)

    def constraint(self, x_final):
        return self.problem.constraint(x_final)

    def constraint_jacobian(self):
        return self.problem.constraint_jacobian()
