"""orbit_env: validated low-thrust orbit dynamics and the Gymnasium orbit-raising environment.

Public API:

* :class:`Scenario`, :class:`KeplerianElements`, :class:`ReferenceQuantities`: the problem,
  in physical units, and its adimensionalisation (paper eq. (2)).
* :func:`propagate`: piecewise-constant thrust -> :class:`Trajectory`.
* :class:`StageMap`: the discrete dynamics shared by the environment and the optimiser.
* The environments ``orbit_env/OrbitRaising-v0`` (standard observation) and
  ``orbit_env/OrbitRaising-v1`` (guidance observation), registered on import.
"""

from .constants import G0_M_S2, J2, MU_KM3_S2, R_EARTH_KM
from .elements import KeplerianElements
from .propagate import Trajectory, initial_state, propagate, states_to_kepler, target_state
from .sampler import ScenarioSampler
from .scenario import ReferenceQuantities, Scenario
from .stage_map import StageMap

__all__ = [
    "G0_M_S2",
    "J2",
    "MU_KM3_S2",
    "R_EARTH_KM",
    "KeplerianElements",
    "ReferenceQuantities",
    "Scenario",
    "ScenarioSampler",
    "StageMap",
    "Trajectory",
    "initial_state",
    "propagate",
    "states_to_kepler",
    "target_state",
]

__version__ = "0.1.0"

ENV_ID = "orbit_env/OrbitRaising-v0"
#: The same environment with the guidance observation (``observation="guidance"``).
GUIDANCE_ENV_ID = "orbit_env/OrbitRaising-v1"


def _register() -> None:
    from gymnasium.envs.registration import register, registry

    for env_id, kwargs in ((ENV_ID, {}), (GUIDANCE_ENV_ID, {"observation": "guidance"})):
        if env_id not in registry:
            register(
                id=env_id,
                entry_point="orbit_env.envs.orbit_raising:OrbitRaisingEnv",
                vector_entry_point="orbit_env.envs.vector:OrbitRaisingVectorEnv",
                kwargs=kwargs,
            )


_register()
