"""Reproduce the paper's results: ``python -m sar_gym.reproduce --out DIR``.

Writes, for the two-link (Section V-A) and five-link (Section V-B) runs:

* ``fig2c_two_link.png`` and ``fig3c_five_link.png``: Q_e against Q_e,d (dashed), x and y columns,
  one row per edge, as the paper's Fig. 2c and Fig. 3c;
* ``frames_two_link.png`` and ``frames_five_link.png``: the robot at a few instants, desired shape
  ghosted;
* ``multipliers_two_link.png`` and ``multipliers_five_link.png``: lambda(t) and sigma(J)(t), the
  smallest eigenvalue of J = L_e ⊙ Q_e Q_e^T (the remark after Fig. 3);
* ``residual_bound_two_link.png``: the residual field ||X_j(t)||, X_j = -Q_e^T Λ L_e e_j, of the
  two-link run against the bound beta_2 / sigma(J) Σ_j ||e_v,j||² of eq. (bound) (Section IV,
  "Upperbound of the residual vector field") with the smallest beta_2 that makes it hold, and
  their ratio (:mod:`sar_gym.residual_bound`);
* ``five_link_3d.png``: the five-link flapper in 3D (``scenarios.five_link_3d``, gravity along
  z, the desired shape flapping out of plane): the robot at a few instants and its edge errors;

and prints

* the edge errors |r_ej - r_ej,d| at t = 1, 3 and 6 s of the two paper runs and of the 3D run,
  with the root's height (y in the plane, z in 3D);
* the smallest beta_2 for which eq. (bound) holds along the two-link run, and when it is tight;
* the motivating example's matrices (Section III-A): M(q) of the two pendulums on a cart, with
  its zeros at (2,3) and (3,2), and its dense inverse M(q)^-1, at a sample state.

``--no-plots`` prints only, writing nothing.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sar_gym import scenarios
from sar_gym.reference import TIMES as TABLE_TIMES
from sar_gym.residual_bound import BoundSeries, bound_series
from sar_gym.simulate import Trajectory, simulate

MOTIVATING_Q: tuple[float, float, float] = (0.1, 0.4, -0.3)
"""The sample state q = (q1, q2, q3) (cart position, the two rod angles) of the printed M(q)."""


def root_height_label(dim: int) -> str:
    """The table's label of the root's height, its last coordinate: y in the plane, z in 3D."""
    return f"root {'xyz'[dim - 1]}" if dim <= 3 else "root h"


def error_table(trajs: list[Trajectory], times: tuple[float, ...] = TABLE_TIMES) -> str:
    """The edge-error table, one row per (scenario, edge), plus the root's height (its last
    coordinate: ``root y`` for a planar run, ``root z`` for a 3D one)."""
    width = max([10, *(len(tr.scenario.name) for tr in trajs)])
    head = f"{'scenario':<{width}} {'edge':>6} " + " ".join(f"{f't = {t:g} s':>10}"
                                                             for t in times)
    lines = [head, "-" * len(head)]
    for tr in trajs:
        idx = [tr.at(t) for t in times]
        name = f"{tr.scenario.name:<{width}}"
        for j in range(tr.edge_error.shape[1]):
            vals = " ".join(f"{tr.edge_error[k, j]:>10.5g}" for k in idx)
            lines.append(f"{name} {j + 1:>6} {vals}")
        vals = " ".join(f"{tr.Q[k, 0, -1]:>10.5g}" for k in idx)
        lines.append(f"{name} {root_height_label(tr.Q.shape[-1]):>6} {vals}")
    return "\n".join(lines)


def beta2_line(series: BoundSeries) -> str:
    """The printed summary of eq. (bound) along the two-link run."""
    return (f"smallest beta_2 for which eq. (bound) holds along the two-link run: "
            f"{series.beta2:.10g} (tight at t = {series.t_at_max:.2f} s)")


def _matrix(A: np.ndarray, indent: str = "    ") -> list[str]:
    return [indent + " ".join(f"{v:>13.8g}" for v in row) for row in A]


def motivating_example(q: tuple[float, float, float] = MOTIVATING_Q) -> str:
    """Section III-A: M(q) and M(q)^-1 of the two pendulums on a cart at the state ``q``.

    M(q) comes from :func:`sar_gym.minimal_coordinates.cart_pendulums_mass_matrix`, with the
    masses and rod lengths of ``scenarios.cart_two_pendulums()``. M has zeros at (2,3) and (3,2)
    (q2 and q3 are not coupled through the inertia); its inverse is dense, so a force on one
    pendulum accelerates the other: the loss of sparsity that motivates the graph form.
    If either piece is missing the text says so instead.
    """
    title = "Motivating example (Section III-A): two pendulums on a cart"
    try:
        from sar_gym.minimal_coordinates import cart_pendulums_mass_matrix

        system = scenarios.cart_two_pendulums().system
    except (ImportError, AttributeError) as exc:
        return f"{title}: not available ({exc})"
    m, ell = np.asarray(system.masses, float), np.asarray(system.lengths, float)
    M = cart_pendulums_mass_matrix(q, m, ell)
    Minv = np.linalg.inv(M)
    fmt = ", ".join
    lines = [
        f"{title}, m = ({fmt(f'{v:g}' for v in m)}), l = ({fmt(f'{v:g}' for v in ell)}), "
        f"q = ({fmt(f'{v:g}' for v in q)})",
        "M(q) =", *_matrix(M),
        "M(q)^-1 =", *_matrix(Minv),
        f"M(q) has zeros at (2,3) and (3,2): M_23 = {M[1, 2]:g}, M_32 = {M[2, 1]:g} (q2 and q3 "
        "are not coupled through the inertia);",
        f"M(q)^-1 is dense: (M^-1)_23 = {Minv[1, 2]:.8g}, {int(np.sum(Minv != 0))} of 9 entries "
        "nonzero (a force on one pendulum accelerates the other).",
    ]
    return "\n".join(lines)


def plot_edges(tr: Trajectory, path: Path, title: str) -> None:
    """Fig. 2c / 3c style: Q_e (blue) and Q_e,d (black, dashed); rows are edges, columns x and y."""
    import matplotlib.pyplot as plt

    ne = tr.Qe.shape[1]
    fig, axes = plt.subplots(ne, 2, figsize=(8, 1.6 * ne + 0.8), sharex=True, squeeze=False)
    for j in range(ne):
        for a, coord in enumerate("xy"):
            ax = axes[j, a]
            ax.plot(tr.t, tr.Qe[:, j, a], color="tab:blue", lw=1.4)
            ax.plot(tr.t, tr.Qe_desired[:, j, a], color="black", ls="--", lw=1.0)
            ax.set_ylabel(f"$r_{{e{j + 1},{coord}}}$ [m]")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _draw_robot(ax: Any, tr: Trajectory, k: int, *, ghost: str, ghost_lw: float,
                sizes: tuple[float, float], **scatter: Any) -> NDArray[np.float64]:
    """Sample k of ``tr`` on ``ax`` (2-D or 3-D): the desired shape ghosted (dashed, hung from
    the actual root), the rods black, the followers blue and the leader a red ring; returns Q."""
    tree = tr.scenario.system.tree
    Q = tr.Q[k]
    Q_desired = tree.nodes_from_edges(tr.Qe_desired[k], root=Q[0])
    for tail, head in tree.edges:
        ax.plot(*Q_desired[[tail, head]].T, color=ghost, ls="--", lw=ghost_lw)
        ax.plot(*Q[[tail, head]].T, color="black", lw=2.0)
    ax.scatter(*Q[1:].T, s=sizes[0], color="tab:blue", **scatter)
    leader = {**scatter, "zorder": scatter["zorder"] + 1} if "zorder" in scatter else scatter
    ax.scatter(*Q[0], s=sizes[1], facecolor="white", edgecolor="red", lw=2, **leader)
    return Q


def plot_frames(
    tr: Trajectory, path: Path, times: tuple[float, ...] = (0.0, 1.0, 3.0, 6.0)
) -> None:
    """The robot at a few instants: rods, masses (leader in red), the desired shape ghosted."""
    import matplotlib.pyplot as plt

    tree = tr.scenario.system.tree
    fig, axes = plt.subplots(1, len(times), figsize=(3.2 * len(times), 3.4))
    reach = float(np.max(np.abs(tr.Qe))) * (tree.depth.max() + 0.5)
    for ax, t in zip(axes, times, strict=True):
        k = tr.at(t)
        Q = _draw_robot(ax, tr, k, ghost="0.7", ghost_lw=1.5, sizes=(40, 80), zorder=3)
        ax.set_xlim(Q[0, 0] - reach, Q[0, 0] + reach)
        ax.set_ylim(Q[0, 1] - reach, Q[0, 1] + reach)
        ax.set_aspect("equal")
        ax.set_title(f"t = {tr.t[k]:.2f} s")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{tr.scenario.name}: robot (black), desired shape (grey, dashed), leader (red)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_multipliers(tr: Trajectory, path: Path) -> None:
    """lambda_j(t) and the smallest eigenvalue of J over the run."""
    import matplotlib.pyplot as plt

    sigma = tr.scenario.system.min_eig_J(tr.Q)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for j in range(tr.lam.shape[1]):
        ax1.plot(tr.t, tr.lam[:, j], lw=1.2, label=f"$\\lambda_{{{j + 1}}}$")
    ax1.set_ylabel("$\\lambda$ [N/m]")
    ax1.legend(ncol=min(5, tr.lam.shape[1]), fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.plot(tr.t, sigma, color="tab:purple")
    ax2.set_ylabel("$\\sigma(J)$")
    ax2.set_xlabel("t [s]")
    ax2.grid(alpha=0.3)
    fig.suptitle(f"{tr.scenario.name}: multipliers and smallest eigenvalue of J "
                 f"(min at t = {tr.t[np.argmin(sigma)]:.2f} s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_residual_bound(series: BoundSeries, path: Path, name: str = "two_link") -> None:
    """Eq. (bound) along a run: ||X_j(t)|| for every edge against beta_2 / sigma(J) Σ ||e_v,j||²
    with the smallest beta_2 (tight at one instant, marked), log y-axis; below, the ratio
    max_j ||X_j|| sigma(J) / Σ ||e_v,j||² whose supremum is beta_2."""
    import matplotlib.pyplot as plt

    counted = np.isfinite(series.ratio)  # the samples the supremum runs over
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True,
                                   gridspec_kw={"height_ratios": [1.6, 1]})
    styles = ["-", "--", "-.", ":"]
    for j in range(series.X_norm.shape[1]):
        ax1.plot(series.t, np.where(counted, series.X_norm[:, j], np.nan), lw=1.4,
                 ls=styles[j % len(styles)], label=f"$\\|X_{{{j + 1}}}\\|_2$")
    ax1.plot(series.t, np.where(counted, series.bound, np.nan), color="black", lw=1.0,
             ls=(0, (4, 2)), label=r"$\frac{\beta_2}{\sigma(J)}\sum_j \|e_{v,j}\|^2$")
    k = series.k_max
    ax1.plot(series.t[k], series.bound[k], "o", ms=7, mfc="none", mec="red",
             label=f"tight at t = {series.t_at_max:.2f} s")
    ax1.set_yscale("log")
    ax1.set_ylabel("[m/s²]")
    ax1.legend(fontsize=8, loc="lower left")
    ax1.grid(alpha=0.3, which="both")
    ax2.plot(series.t, series.ratio, color="tab:purple", lw=1.2,
             label=r"$\max_j \|X_j\|\,\sigma(J) / \sum_j \|e_{v,j}\|^2$")
    ax2.axhline(series.beta2, color="red", lw=0.9, ls="--",
                label=f"$\\beta_2$ = {series.beta2:.4g}")
    ax2.plot(series.t[k], series.ratio[k], "o", ms=6, mfc="none", mec="red")
    ax2.set_ylabel("ratio")
    ax2.set_xlabel("t [s]")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(f"{name}: residual field $X_j = -Q_e^\\top \\Lambda L_e e_j$ and eq. (bound)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_3d(tr: Trajectory, path: Path, times: tuple[float, ...] = (0.0, 1.0, 3.0, 6.0)) -> None:
    """A 3D run: the robot at a few instants in 3D axes (rods black, the desired shape grey and
    dashed, hung from the actual root, the leader red) and the edge errors |r_ej - r_ej,d| (t)."""
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3d projection)

    tree = tr.scenario.system.tree
    times = tuple(t for t in times if t <= tr.t[-1] + 1e-9) or (float(tr.t[-1]),)
    fig = plt.figure(figsize=(3.4 * max(len(times), 3), 7.4))
    grid = fig.add_gridspec(2, len(times), height_ratios=[1.5, 1])
    reach = float(np.max(np.linalg.norm(tr.Qe, axis=-1))) * (tree.depth.max() + 0.25)
    for i, t in enumerate(times):
        ax = fig.add_subplot(grid[0, i], projection="3d")
        k = tr.at(t)
        Q = _draw_robot(ax, tr, k, ghost="0.6", ghost_lw=1.3, sizes=(30, 60), depthshade=False)
        for a, set_lim in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
            set_lim(Q[0, a] - reach, Q[0, a] + reach)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x", labelpad=-8)
        ax.set_ylabel("y", labelpad=-8)
        ax.set_zlabel("z", labelpad=-8)
        ax.tick_params(labelsize=6, pad=0)
        ax.set_title(f"t = {tr.t[k]:.2f} s", fontsize=10)
    ax = fig.add_subplot(grid[1, :])
    for j in range(tr.edge_error.shape[1]):
        ax.plot(tr.t, tr.edge_error[:, j], lw=1.2, label=f"$e_{{{j + 1}}}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$|r_{ej} - r_{ej,d}|$ [m]")
    ax.legend(ncol=min(6, tr.edge_error.shape[1]), fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(f"{tr.scenario.name}: robot (black), desired shape (grey, dashed), "
                 "leader (red); gravity along -z")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> list[Trajectory]:
    """Run the CLI; returns the trajectories of the table (two-link, five-link and, where
    ``scenarios.five_link_3d`` exists, the 3D five-link run)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/reproduce"), help="output folder")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    parser.add_argument("--dt", type=float, default=0.01, help="sampling period and RK4 step")
    parser.add_argument("--no-plots", action="store_true", help="print the tables only")
    args = parser.parse_args(argv)

    runs = [(scenarios.two_link(), "fig2c_two_link.png", "Fig. 2c: two-link SAR system"),
            (scenarios.five_link(), "fig3c_five_link.png", "Fig. 3c: five-link SAR system")]
    trajs = [simulate(sc, args.duration, args.dt) for sc, _, _ in runs]
    make_3d = getattr(scenarios, "five_link_3d", None)
    traj_3d = simulate(make_3d(), args.duration, args.dt) if make_3d is not None else None
    try:
        series: BoundSeries | None = bound_series(trajs[0])
    except ValueError as exc:  # e.g. --duration 0: the robot never moves
        series, no_bound = None, str(exc)
    if not args.no_plots:
        import matplotlib

        matplotlib.use("Agg")
        args.out.mkdir(parents=True, exist_ok=True)
        for tr, (sc, name, title) in zip(trajs, runs, strict=True):
            plot_edges(tr, args.out / name, title)
            plot_frames(tr, args.out / f"frames_{sc.name}.png")
            plot_multipliers(tr, args.out / f"multipliers_{sc.name}.png")
        if series is not None:
            plot_residual_bound(series, args.out / "residual_bound_two_link.png", "two_link")
        if traj_3d is not None:
            plot_3d(traj_3d, args.out / "five_link_3d.png")
    table_trajs = trajs + ([traj_3d] if traj_3d is not None else [])
    print("Edge errors |r_ej - r_ej,d| (and the root's height y) of the paper's runs"
          + (" and of the 3D five-link run (root height z)" if traj_3d is not None else ""))
    print(error_table(table_trajs))
    if traj_3d is None:
        print("(the 3D run is skipped: sar_gym.scenarios has no five_link_3d)")
    print()
    print(beta2_line(series) if series is not None else f"eq. (bound) not evaluated: {no_bound}")
    print()
    print(motivating_example())
    if not args.no_plots:
        print(f"\nfigures written to {args.out}/")
    return table_trajs


if __name__ == "__main__":
    main()
