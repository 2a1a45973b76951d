"""Figures 4-7 of the paper from a :class:`~ddp_baseline.api.DDPResult` (matplotlib, Agg), and
the energy optimum's thrust against the propellant optimum's."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from orbit_env.constants import R_EARTH_KM  # noqa: E402
from orbit_env.elements import kepler_to_cartesian, mee_to_cartesian  # noqa: E402
from orbit_env.propagate import Trajectory, propagate  # noqa: E402

from .api import DDPResult  # noqa: E402

ELEMENT_LABELS = ("a [km]", "e [-]", "i [deg]", "RAAN [deg]", "arg. of pericentre [deg]",
                  "true anomaly [deg]")


def dense_positions_km(result_or_thrust, scenario, elements: str, refine: int = 4) -> np.ndarray:
    """Cartesian positions ``(refine * N + 1, 3)`` [km] along a transfer.

    The scenario is replayed with ``refine`` times more stages of ``n_substeps / refine`` RK4
    steps each (same thrust repeated), which are *the same RK4 steps* when ``refine`` divides
    ``n_substeps``; otherwise it is simply a finer sampling.
    """
    thrust = np.asarray(result_or_thrust, dtype=float)
    sub = max(1, scenario.n_substeps // refine) if scenario.n_substeps % refine == 0 else scenario.n_substeps
    fine = scenario.replace(n_stages=scenario.n_stages * refine, n_substeps=sub)
    traj = propagate(fine, np.repeat(thrust, refine, axis=0), elements=elements)
    orbit = traj.states[:, :6]
    rv = mee_to_cartesian(orbit) if elements == "mee" else kepler_to_cartesian(orbit)
    return rv[:, :3] * scenario.reference.length_km


def figure4_spiral(result: DDPResult, nominal: Trajectory, path: pathlib.Path) -> None:
    sc = result.scenario
    nom = dense_positions_km(nominal.thrust_N, sc, result.elements)
    opt = dense_positions_km(result.thrust_N, sc, result.elements)
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*nom.T, lw=0.6, color="tab:gray", label="nominal (0.6 N tangential)")
    ax.plot(*opt.T, lw=0.8, color="tab:blue", label="DDP optimal")
    ax.scatter(*opt[0], color="tab:green", s=25, label="departure")
    ax.scatter(*opt[-1], color="tab:red", s=25, label="arrival (optimal)")
    u, v = np.mgrid[0:2 * np.pi:30j, 0:np.pi:15j]
    ax.plot_wireframe(R_EARTH_KM * np.cos(u) * np.sin(v), R_EARTH_KM * np.sin(u) * np.sin(v),
                      R_EARTH_KM * np.cos(v), color="tab:cyan", lw=0.2, alpha=0.5)
    lim = np.max(np.abs(opt)) * 1.05
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-lim, lim)
    ax.set_box_aspect((1, 1, 1))
    # look roughly along the orbit normal so that the spiral (not its edge) is seen
    raan = np.radians(sc.initial.raan_deg)
    ax.view_init(elev=20.0, azim=float(np.degrees(raan)) - 90.0 + 15.0)
    ax.set_xlabel("x [km]")
    ax.set_ylabel("y [km]")
    ax.set_zlabel("z [km]")
    ax.set_title("Fig. 4: nominal vs optimal trajectory (inertial, Earth-centred)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _control_figure(t_h, thrust, title, path, magnitude_only=False):
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    mag = np.linalg.norm(thrust, axis=1)
    axes[0].step(t_h, mag, where="post", color="k")
    axes[0].set_ylabel("|u| [N]")
    axes[0].grid(alpha=0.3)
    for j, (name, color) in enumerate(zip(("u_t (tangential)", "u_n (normal)", "u_h (out of plane)"),
                                          ("tab:blue", "tab:orange", "tab:green"))):
        axes[1].step(t_h, thrust[:, j], where="post", color=color, label=name, lw=0.9)
    axes[1].set_ylabel("thrust, TNH [N]")
    axes[1].set_xlabel("time [h]")
    axes[1].legend(fontsize=8, loc="best")
    axes[1].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def figure7_elements(result: DDPResult, nominal: Trajectory, path: pathlib.Path) -> None:
    t_h = result.t_s / 3600.0
    target = result.scenario.target.as_array()
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    for j, ax in enumerate(axes.flat):
        ax.plot(t_h, nominal.kepler[:, j], color="tab:gray", lw=0.8, label="nominal")
        ax.plot(t_h, result.kepler[:, j], color="tab:blue", lw=0.9, label="DDP optimal")
        if j < 5 or result.rendezvous:
            ax.axhline(target[j], color="tab:red", ls="--", lw=0.8, label="target")
        ax.set_ylabel(ELEMENT_LABELS[j])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [h]")
    fig.suptitle("Fig. 7: osculating orbital elements vs time")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def paper_figures(result: DDPResult, out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """Writes Figs. 4-7 as PNG into ``out_dir``; returns the paths."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    nominal = propagate(result.scenario, elements=result.elements)
    t_h = result.t_s[:-1] / 3600.0
    paths = [out / "fig4_trajectory.png", out / "fig5_nominal_control.png",
             out / "fig6_optimal_control.png", out / "fig7_elements.png"]
    figure4_spiral(result, nominal, paths[0])
    _control_figure(t_h, nominal.thrust_N, "Fig. 5: nominal control (first guess)", paths[1])
    _control_figure(t_h, result.thrust_N,
                    f"Fig. 6: DDP optimal control, TNH (cost {result.cost_N2s:.1f} N$^2$s)", paths[2])
    figure7_elements(result, nominal, paths[3])
    return paths


#: A stage is shaded as coasting in :func:`figure_propellant` below this fraction of the bound.
COAST_FRACTION = 0.01


def figure_propellant(energy: DDPResult, propellant: DDPResult, path: str | pathlib.Path) -> pathlib.Path:
    """The thrust magnitude of the energy optimum against the propellant optimum's, the stages
    that coast (thrust below :data:`COAST_FRACTION` of the bound) shaded, with each one's
    propellant; returns the path."""
    path = pathlib.Path(path)
    t_h = propellant.t_s[:-1] / 3600.0
    bound = propellant.scenario.u_max_N
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, sharey=True)
    for ax, result, color, name in ((axes[0], energy, "tab:blue", "energy optimum (min sum|u|$^2$dt)"),
                                    (axes[1], propellant, "tab:red", "propellant optimum (min sum|u|dt)")):
        mag = np.linalg.norm(result.thrust_N, axis=1)
        ax.step(t_h, mag, where="post", color=color, lw=0.8)
        coasting = mag < COAST_FRACTION * bound
        ax.fill_between(t_h, 0.0, bound, where=coasting, step="post", color="0.85", lw=0,
                        label=f"coast (|u| < {COAST_FRACTION:.0%} of u_max)")
        ax.axhline(bound, color="k", ls=":", lw=0.7)
        ax.set_ylabel("|u| [N]")
        ax.set_title(f"{name}: propellant {result.propellant_kg:.4f} kg, "
                     f"{result.cost_N2s:.0f} N$^2$s", fontsize=10)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8, loc="upper right")
    axes[1].set_xlabel("time [h]")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
