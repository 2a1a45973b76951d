"""Headless drawings of transfers (matplotlib, Agg backend)."""

from __future__ import annotations

import numpy as np

from .constants import R_EARTH_KM
from .elements import kepler_to_mee, mee_to_cartesian
from .scenario import Scenario

#: Points drawn per stage between two stored states (along the osculating orbit).
POINTS_PER_STAGE = 6


def spiral_km(states: np.ndarray, elements: str, length_km: float) -> np.ndarray:
    """Inertial positions [km] along a trajectory of adimensional states ``(N+1, 7)``.

    Between stored states the path follows the osculating orbit of the earlier state, from
    its true longitude to the next one's, so 40 stages a revolution still draw a smooth spiral.
    """
    orbit = np.asarray(states, dtype=float)[:, :6]
    mee = kepler_to_mee(orbit) if elements == "kepler" else orbit.copy()
    if len(mee) < 2:
        return mee_to_cartesian(mee)[:, :3] * length_km
    frac = np.linspace(0.0, 1.0, POINTS_PER_STAGE, endpoint=False)
    dense = np.repeat(mee[:-1], POINTS_PER_STAGE, axis=0)
    dL = np.repeat(mee[1:, 5] - mee[:-1, 5], POINTS_PER_STAGE)
    dense[:, 5] += np.tile(frac, len(mee) - 1) * dL
    dense = np.vstack([dense, mee[-1:]])
    return mee_to_cartesian(dense)[:, :3] * length_km


def orbit_ellipse_km(kepler_phys: np.ndarray, n: int = 180) -> np.ndarray:
    """Positions [km] ``(n, 3)`` around the orbit ``(a_km, e, i_deg, raan_deg, argp_deg, nu_deg)``."""
    k = np.array(kepler_phys, dtype=float)
    kep = np.tile(np.r_[1.0, k[1], np.radians(k[2:5]), 0.0], (n, 1))
    kep[:, 5] = np.linspace(0.0, 2.0 * np.pi, n)
    return mee_to_cartesian(kepler_to_mee(kep))[:, :3] * k[0]


def draw_transfer(ax, scenario: Scenario, positions_km: list[tuple[np.ndarray, str, str]]) -> None:
    """Draws the Earth, the initial and target orbits and labelled paths on a 3-D axis."""
    u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    ax.plot_wireframe(
        R_EARTH_KM * np.cos(u) * np.sin(v), R_EARTH_KM * np.sin(u) * np.sin(v), R_EARTH_KM * np.cos(v),
        color="0.75", linewidth=0.3,
    )
    for orbit, colour, label in ((scenario.initial, "tab:green", "initial orbit"),
                                 (scenario.target, "tab:red", "target orbit")):
        e = orbit_ellipse_km(orbit.as_array())
        ax.plot(e[:, 0], e[:, 1], e[:, 2], color=colour, linewidth=1.2, label=label)
    for path, colour, label in positions_km:
        ax.plot(path[:, 0], path[:, 1], path[:, 2], color=colour, linewidth=0.5, label=label)
        ax.scatter(*path[-1], color=colour, s=12)
    lim = 1.05 * max(scenario.initial.a_km, scenario.target.a_km) * (1 + scenario.target.e)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-lim, lim)
    ax.set_box_aspect((1, 1, 1))
    # Look at the target orbit's plane obliquely, from near its normal (azimuth raan - 90).
    ax.view_init(elev=20.0, azim=scenario.target.raan_deg - 90.0 + 35.0)
    ax.set_xlabel("x [km]")
    ax.set_ylabel("y [km]")
    ax.set_zlabel("z [km]")
    ax.legend(loc="upper left", fontsize=7)


def render_transfer(scenario: Scenario, states: np.ndarray, elements: str, size_px: int = 480) -> np.ndarray:
    """An RGB image ``(size_px, size_px, 3)`` uint8 of the transfer flown so far."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    path = spiral_km(states, elements, scenario.reference.length_km)
    draw_transfer(ax, scenario, [(path, "tab:blue", "spacecraft")])
    ax.set_title(f"stage {len(states) - 1} / {scenario.n_stages}", fontsize=9)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
