"""Reports of a comparison: bootstrap CIs, report.json / report.md, figures and GIFs.

The metrics (defined in :mod:`agents.evaluation.episodes`, restated in every report.md by
:func:`metric_notes`): ``effort`` is the mean over steps and rods of ‖u_j‖, the edge input the
policy chose (m/s²), and ``success`` is 1 for an episode that ran its full length with every
rod's RMS edge error over the last second below 5% of its length. On an env that checks
collisions (issue 20) the summaries and tables gain ``cost`` (the episode cost),
``collision_rate`` (the fraction of episodes with a cost > 0) and ``min_clearance`` (m).
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

POLICY_LABELS = {"ppo": "PPO", "ppo_residual": "PPO (residual)",
                 "ppo_robust": "PPO (robust: domain-randomised)",
                 "ppo_lagrangian": "PPO-Lagrangian", "ppo_shielded": "PPO (shielded)",
                 "ppo_balanced": "PPO + LQR catch",
                 "baseline": "paper controller (paper gains)",
                 "baseline_tuned": "paper controller (tuned gains)",
                 "safety_filter": "CBF-QP safety filter (paper law nominal)",
                 "torque_mapped": "paper law mapped onto the motors (paper gains)",
                 "torque_mapped_tuned": "paper law mapped onto the motors (tuned gains)",
                 "computed_torque": "computed torque (tuned gains)",
                 "shape_cycle": "hand-made shape cycle (open loop, joint PD)",
                 "shape_cycle_feedback": "hand-made shape cycle closed on the turn"}
POLICY_COLORS = {"ppo": "tab:blue", "ppo_residual": "tab:purple", "ppo_robust": "tab:red",
                 "ppo_lagrangian": "tab:cyan", "ppo_shielded": "tab:olive",
                 "ppo_balanced": "tab:gray",
                 "baseline": "tab:orange", "baseline_tuned": "tab:green",
                 "safety_filter": "tab:brown", "torque_mapped": "tab:orange",
                 "torque_mapped_tuned": "tab:green", "computed_torque": "tab:pink",
                 "shape_cycle": "black", "shape_cycle_feedback": "dimgray"}
COLUMNS = ("return", "rms_edge_error", "worst_half_rms", "final_edge_error", "effort",
           "peak_lambda", "success")
COST_COLUMNS = ("cost", "collision_rate", "min_clearance")  # where the env checks collisions


def bootstrap_ci(values: NDArray, stat=np.mean, n_boot: int = 2000, level: float = 0.95,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of ``stat`` over episodes (seeded, so reports are reproducible)."""
    v = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(n_boot, v.size))
    boots = v[idx].mean(axis=1) if stat is np.mean else np.apply_along_axis(stat, 1, v[idx])
    lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def worst_half_mean(values: NDArray) -> float:
    """Mean of the worst (largest) half of the values: a CVaR-style figure at 50%."""
    v = np.sort(np.asarray(values, dtype=float))
    return float(v[v.size // 2:].mean())


def summarize(metrics: dict[str, NDArray]) -> dict[str, dict[str, float]]:
    """Mean and 95% bootstrap CI of each metric, plus the worst-half RMS."""
    out = {}
    for name, values in metrics.items():
        lo, hi = bootstrap_ci(values)
        out[name] = {"mean": float(np.mean(values)), "ci_low": lo, "ci_high": hi}
    rms = metrics["rms_edge_error"]
    lo, hi = bootstrap_ci(rms, stat=worst_half_mean)
    out["worst_half_rms"] = {"mean": worst_half_mean(rms), "ci_low": lo, "ci_high": hi}
    if "cost" in metrics:  # the fraction of episodes with a collision, by the same bootstrap
        hit = (np.asarray(metrics["cost"], dtype=float) > 0).astype(float)
        lo, hi = bootstrap_ci(hit)
        out["collision_rate"] = {"mean": float(hit.mean()), "ci_low": lo, "ci_high": hi}
    out["episodes"] = {"mean": float(len(rms)), "ci_low": float(len(rms)),
                       "ci_high": float(len(rms))}
    return out


def columns(summary: dict[str, Any]) -> tuple[str, ...]:
    """The table's columns: :data:`COLUMNS`, and :data:`COST_COLUMNS` where the summaries have
    them (an env that checks collisions)."""
    first = next(iter(summary.values()), {})
    return COLUMNS + tuple(c for c in COST_COLUMNS if c in first)


def _fmt(entry: dict[str, float], name: str) -> str:
    if name in ("success", "collision_rate"):
        lo, mid, hi = (100 * entry[k] for k in ("ci_low", "mean", "ci_high"))
        return f"{mid:.0f}% [{lo:.0f}, {hi:.0f}]"
    return f"{entry['mean']:.4g} [{entry['ci_low']:.4g}, {entry['ci_high']:.4g}]"


def markdown_table(summary: dict[str, Any]) -> str:
    """One row per policy, each cell "mean [95% CI]"."""
    cols = columns(summary)
    head = "| policy | " + " | ".join(cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 1)]
    for name, s in summary.items():
        cells = " | ".join(_fmt(s[c], c) for c in cols)
        lines.append(f"| {name} | {cells} |")
    return "\n".join(lines)


def write(out: Path, summary: dict[str, Any], meta: dict[str, Any]) -> None:
    """report.json (one entry per policy plus ``meta``) and report.md."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps({**summary, "meta": meta}, indent=2))
    lines = [f"# {meta.get('env_id', '')}: PPO against the paper's controller", "",
             f"{int(meta.get('episodes', 0))} held-out episodes per policy (seeds "
             f"{meta.get('seed')} onwards); each cell is the mean over episodes "
             "[95% bootstrap CI].", "", markdown_table(summary), "",
             metric_notes(meta.get("success_fraction", 0.05),
                          cost="collision_rate" in next(iter(summary.values()), {}),
                          torque=_torque(summary))]
    lines += _meta_lines(meta, _torque(summary))
    (out / "report.md").write_text("\n".join(lines) + "\n")


def _torque(policies: Any) -> bool:
    """Whether a comparison's policies are joint-torque ones (their analytic names say so:
    :func:`agents.evaluation.policies.analytic_names`)."""
    return "torque_mapped" in policies or "torque_mapped_tuned" in policies


def metric_notes(success_fraction: float = 0.05, cost: bool = False,
                 torque: bool = False) -> str:
    """The footnote that defines every column of :data:`COLUMNS` (and, with ``cost``, of
    :data:`COST_COLUMNS`; with ``torque``, effort on joint torques)."""
    return ("- return: sum of rewards; rms_edge_error: RMS of ‖r_ej − r_ej,d‖ over the episode "
            "(m); worst_half_rms: mean RMS of the worst half of the episodes; final_edge_error: "
            "RMS over rods at the last step (m); effort: mean over steps and rods of ‖u_j‖, the "
            "edge input the policy chose (u_max·|a_j| for tangential actions), m/s²; "
            "peak_lambda: max |λ_j| (N/m); success: the episode ran its full length and every "
            "rod's RMS edge error over the last second is below "
            f"{100 * success_fraction:.0f}% of its length." + (TORQUE_NOTES if torque else "")
            + (COST_NOTES if cost else ""))


TORQUE_NOTES = ("\n- joint torques (issue 22): effort is the mean over steps and motors of "
                "‖τ_j‖ = torque_max ‖a_j‖ (N m); torque_mapped: the paper's law mapped onto the "
                "motors (least squares in the M⁻¹ metric), computed_torque: inverse dynamics "
                "through Theorem 1 (sar_gym/torque_control.py).")


COST_NOTES = ("\n- cost: the episode cost, the sum over steps of info[\"cost\"] (1 for a control "
              "period in which any rod-rod or rod-obstacle clearance was negative at any RK4 "
              "substep), Safety-Gymnasium's convention; collision_rate: the fraction of episodes "
              "with an episode cost > 0; min_clearance: the smallest clearance of the episode "
              "(m, negative: in contact).")


def _meta_lines(meta: dict[str, Any], torque: bool = False) -> list[str]:
    lines = []
    if meta.get("tuned_gains") and torque:
        g = meta["tuned_gains"]
        lines.append(f"- torque_mapped_tuned, computed_torque: k_c = {g['kc']:g}, k_v = "
                     f"{g['kv']:g} (grid search of the mapped law on the env's reward, "
                     "agents/evaluation/tuning.py); torque_mapped: the scenario's gains.")
    elif meta.get("tuned_gains"):
        g = meta["tuned_gains"]
        lines.append(f"- baseline_tuned: k_c = {g['kc']:g}, k_v = {g['kv']:g} (grid search on "
                     "the env's reward, agents/evaluation/tuning.py); baseline: the paper's k_c = "
                     "k_v = 10.")
    if meta.get("env_kwargs"):
        lines.append(f"- env kwargs: {json.dumps(meta['env_kwargs'])}")
    for key in ("training", "machine"):
        if meta.get(key):
            lines.append(f"- {key}: " + ", ".join(f"{k} = {v}" for k, v in meta[key].items()))
    return lines


def write_conditions(out: Path, summaries: dict[str, dict[str, Any]],
                     episodes: dict[str, dict[str, Any]], meta: dict[str, Any]) -> None:
    """report.json (``conditions``: preset -> policy -> summary; ``episodes``: preset -> policy
    -> metric -> per-episode values; ``meta``) and report.md, one table per preset."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(
        {"conditions": summaries, "episodes": episodes, "meta": meta}, indent=2))
    n = int(meta.get("episodes", 0))
    lines = [f"# {meta.get('env_id', '')}: the policies under conditions", "",
             f"{n} held-out episodes per policy and condition (seeds {meta.get('seed')} "
             "onwards, the same episodes under every condition); each cell is the mean over "
             "episodes [95% bootstrap CI]. The conditions are sar_gym.conditions' presets, "
             "applied on top of the env kwargs.", ""]
    kwargs = meta.get("conditions", {})
    for name, summary in summaries.items():
        lines += [f"## {name}", "", f"env kwargs: `{json.dumps(kwargs.get(name, {}))}`", "",
                  markdown_table(summary), ""]
    first = next(iter(next(iter(summaries.values()), {}).values()), {})
    torque = _torque(next(iter(summaries.values()), {}))
    lines.append(metric_notes(meta.get("success_fraction", 0.05), cost="collision_rate" in first,
                              torque=torque))
    if meta.get("robustness"):
        lines.append(f"- robustness: mean RMS edge error against each sweep's magnitude in "
                     f"{meta['robustness']['figure']} (data in {meta['robustness']['data']}).")
    lines += _meta_lines(meta, torque)
    (out / "report.md").write_text("\n".join(lines) + "\n")


def learning_curve(points: list[dict[str, float]], baselines: dict[str, float], path: Path,
                   metric: str = "rms_edge_error") -> None:
    """PPO's evaluation metric against training steps, the analytic controllers as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    if points:
        steps = [p["timesteps"] for p in points]
        ax.plot(steps, [p[metric] for p in points], "o-", color="tab:blue", label="PPO")
    styles = {"baseline": ("tab:orange", "--"), "baseline_tuned": ("tab:green", ":"),
              "torque_mapped": ("tab:orange", "--"), "torque_mapped_tuned": ("tab:green", ":")}
    for name, value in baselines.items():
        color, ls = styles.get(name, ("gray", "-."))
        ax.axhline(value, color=color, ls=ls, label=POLICY_LABELS.get(name, name))
    ax.set_xlabel("training steps")
    ax.set_ylabel(metric.replace("_", " ") + (" [m]" if "error" in metric else ""))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def tracking_plot(runs: dict[str, Any], lengths: NDArray, path: Path) -> None:
    """Q_e per rod for each policy on the first evaluation episode, the paper's Fig. 2c/3c style:
    one column per coordinate, one row per rod, the desired trajectory dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ne = len(lengths)
    dim = next(iter(runs.values())).trace["Qe"].shape[-1] if runs else 2
    axes_names = "xyz"[:dim]
    fig, axes = plt.subplots(ne, dim, figsize=(4 * dim, 1.6 * ne + 0.9), sharex=True,
                             squeeze=False)
    colors = POLICY_COLORS
    desired_drawn = False
    for name, run in runs.items():
        tr = run.trace
        for j in range(ne):
            for a, coord in enumerate(axes_names):
                ax = axes[j, a]
                ax.plot(tr["t"], tr["Qe"][:, j, a], color=colors.get(name, "gray"), lw=1.3,
                        label=POLICY_LABELS.get(name, name) if (j, a) == (0, 0) else None)
                if not desired_drawn:
                    ax.plot(tr["t"], tr["Qe_desired"][:, j, a], color="black", ls="--", lw=1.0,
                            label="desired" if (j, a) == (0, 0) else None)
                ax.set_ylabel(f"$r_{{e{j + 1},{coord}}}$ [m]")
                ax.grid(alpha=0.3)
        desired_drawn = True
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Edge coordinates on the first evaluation episode")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def gif(env_id: str, policy: Any, path: Path, seed: int, seconds: float = 4.0,
        every: int = 2, size: int = 240, env_kwargs: dict[str, Any] | None = None) -> None:
    """A short GIF of one episode of ``policy``, rendered with the env's ``rgb_array`` mode."""
    import gymnasium as gym
    from PIL import Image

    env = gym.make(env_id, render_mode="rgb_array", **(env_kwargs or {}))
    if getattr(policy, "acts_through_env", False):  # the CBF-QP filter reads this env's state
        policy = policy.bind(env)
    obs, _ = env.reset(seed=seed)
    frames = []
    dt = env.unwrapped.sar_spec.dt
    steps = round(seconds / dt)
    for k in range(steps):
        if k % every == 0:
            frames.append(Image.fromarray(env.render()).resize((size, size)))
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.close()
    duration = int(1000 * every * dt)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=duration, loop=0,
                   optimize=True)


def cpu_model() -> str | None:
    """The CPU's model name (Linux's /proc/cpuinfo, else platform.processor()), or None."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def machine() -> dict[str, Any]:
    """What made a report, as study.json and report.json record it: the platform, the CPU model
    and torch's CPU capability (``torch.backends.cpu.get_cpu_capability()``, e.g. AVX2 or
    AVX512: torch's CPU kernels, and so a policy's figures, differ between them), the cores, and
    the Python and torch versions."""
    import torch

    return {"platform": platform.platform(), "cpu": cpu_model(),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "cpus": os.cpu_count() or 0, "python": platform.python_version(),
            "torch": torch.__version__}
