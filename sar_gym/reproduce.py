"""Reproduce the paper's results (Section V): ``python -m sar_gym.reproduce --out DIR``.

Writes, for the two-link (Section V-A) and five-link (Section V-B) runs:

* ``fig2c_two_link.png`` and ``fig3c_five_link.png``: Q_e against Q_e,d (dashed), x and y columns,
  one row per edge, as the paper's Fig. 2c and Fig. 3c;
* ``frames_two_link.png`` and ``frames_five_link.png``: the robot at a few instants, desired shape
  ghosted;
* ``multipliers_two_link.png`` and ``multipliers_five_link.png``: lambda(t) and sigma(J)(t), the
  smallest eigenvalue of J = L_e ⊙ Q_e Q_e^T (the remark after Fig. 3);

and prints the edge errors |r_ej - r_ej,d| at t = 1, 3 and 6 s.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sar_gym import scenarios
from sar_gym.reference import TIMES as TABLE_TIMES
from sar_gym.simulate import Trajectory, simulate


def error_table(trajs: list[Trajectory], times: tuple[float, ...] = TABLE_TIMES) -> str:
    """The edge-error table, one row per (scenario, edge), plus the root's height."""
    head = f"{'scenario':<10} {'edge':>6} " + " ".join(f"{f't = {t:g} s':>10}" for t in times)
    lines = [head, "-" * len(head)]
    for tr in trajs:
        idx = [tr.at(t) for t in times]
        for j in range(tr.edge_error.shape[1]):
            vals = " ".join(f"{tr.edge_error[k, j]:>10.5g}" for k in idx)
            lines.append(f"{tr.scenario.name:<10} {j + 1:>6} {vals}")
        vals = " ".join(f"{tr.Q[k, 0, 1]:>10.5g}" for k in idx)
        lines.append(f"{tr.scenario.name:<10} {'root y':>6} {vals}")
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
        Q = tr.Q[k]
        Q_desired = tree.nodes_from_edges(tr.Qe_desired[k], root=Q[0])
        for tail, head in tree.edges:
            ax.plot(*Q_desired[[tail, head]].T, color="0.7", ls="--", lw=1.5)
            ax.plot(*Q[[tail, head]].T, color="black", lw=2.0)
        ax.scatter(*Q[1:].T, s=40, color="tab:blue", zorder=3)
        ax.scatter(*Q[0], s=80, facecolor="white", edgecolor="red", lw=2, zorder=4)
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


def main(argv: list[str] | None = None) -> list[Trajectory]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/reproduce"), help="output folder")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    parser.add_argument("--dt", type=float, default=0.01, help="sampling period and RK4 step")
    parser.add_argument("--no-plots", action="store_true", help="print the table only")
    args = parser.parse_args(argv)

    runs = [(scenarios.two_link(), "fig2c_two_link.png", "Fig. 2c: two-link SAR system"),
            (scenarios.five_link(), "fig3c_five_link.png", "Fig. 3c: five-link SAR system")]
    trajs = [simulate(sc, args.duration, args.dt) for sc, _, _ in runs]
    if not args.no_plots:
        import matplotlib

        matplotlib.use("Agg")
        args.out.mkdir(parents=True, exist_ok=True)
        for tr, (sc, name, title) in zip(trajs, runs, strict=True):
            plot_edges(tr, args.out / name, title)
            plot_frames(tr, args.out / f"frames_{sc.name}.png")
            plot_multipliers(tr, args.out / f"multipliers_{sc.name}.png")
    print("Edge errors |r_ej - r_ej,d| (and the root's height y) of the paper's runs")
    print(error_table(trajs))
    if not args.no_plots:
        print(f"\nfigures written to {args.out}/")
    return trajs


if __name__ == "__main__":
    main()
