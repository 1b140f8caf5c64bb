"""How :class:`agents.training.rod_policy.RodPolicy`'s action cost grows with the number of rods.

Usage::

    python -m benchmarks.rod_policy [--quick] [--out FILE.json]

Times the deterministic action of one set of RodPolicy parameters (default kwargs, CPU) on chains
and random trees of 10 … 1000 rods, for a batch of 1 and of 16 observations: ``forward`` is the
network alone (``policy._predict`` on a prepared tensor under ``torch.no_grad``), ``predict`` is
SB3's whole ``policy.predict`` (numpy in, clipped numpy out). Each figure is the best of
``repeats`` windows. The per-rod cost is µs per call / (batch · rods); its ratio at the largest
over the smallest size is ≈ 1 (or below, as fixed overheads amortise) when the cost is linear in
n. Standalone, like :mod:`benchmarks.ppo_share`: :func:`run` takes sizes and returns a dict, so it
is not part of ``python -m benchmarks``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from agents.training.rod_policy import RodPolicy, rod_width
from benchmarks.harness import machine_info, timings

SIZES = (10, 30, 100, 300, 1000)
BATCHES = (1, 16)
FAMILIES = ("chain", "random")
WINDOW_S = 0.1  # seconds per timing window: small sizes run many calls in one


def upstream(family: str, n_rods: int, rng: np.random.Generator) -> np.ndarray:
    """The ``upstream`` field (1-based, 0 at the leader) of a chain or of a random tree whose
    rods are numbered in random order (so upstream numbers are not smaller than their rods')."""
    if family == "chain":
        return np.arange(n_rods)
    parent = rng.integers(0, np.arange(1, n_rods + 1))  # node i's parent (0: the leader)
    label = rng.permutation(n_rods) + 1  # node i (1..n) is rod number label[i - 1]
    up = np.zeros(n_rods, dtype=np.int64)
    up[label - 1] = np.where(parent == 0, 0, label[np.maximum(parent, 1) - 1])
    return up


def observations(up: np.ndarray, batch: int, rng: np.random.Generator, dim: int = 2
                 ) -> np.ndarray:
    """(batch, n·(5·dim+2)) float32 observations of the tree ``up``: random unit directions,
    rates and desired motion in the env's ranges, action_scale in [1/60, 0.05]."""
    n = len(up)

    def unit() -> np.ndarray:
        v = rng.normal(size=(batch, n, dim))
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def normal(sigma: float) -> np.ndarray:
        return sigma * rng.normal(size=(batch, n, dim))

    rows = np.concatenate([unit(), normal(3), unit(), normal(3), normal(10),
                           np.broadcast_to(up, (batch, n))[..., None].astype(float),
                           rng.uniform(1 / 60, 0.05, size=(batch, n, 1))], axis=-1)
    return rows.reshape(batch, -1).astype(np.float32)


def _best_us(fn: Callable[[], Any], repeats: int, window_s: float) -> float:
    """µs per call of ``fn``: the best of ``repeats`` windows of about ``window_s`` each."""
    t0 = time.perf_counter()
    fn()  # warm-up, and the size of a window
    number = max(1, int(window_s / max(time.perf_counter() - t0, 1e-6)))
    return min(timings(fn, repeats, number, warmup=0)[0]) * 1e6


def run(sizes: Sequence[int] = SIZES, repeats: int = 5, batches: Sequence[int] = BATCHES,
        families: Sequence[str] = FAMILIES, seed: int = 0, window_s: float = WINDOW_S,
        threads: int | None = 1) -> dict[str, Any]:
    """Time every (family, size, batch); the JSON-ready result.

    ``threads``: torch's intra-op threads while timing (restored after; None: leave them). One,
    as train.py trains: on 2 busy cores a second thread makes these small ops far slower.

    Returns ``{"sizes", "batches", "families", "torch_threads", "n_parameters", "rows",
    "per_rod_ratio"}``: each row has ``family``, ``n_rods``, ``batch``, ``forward_us``,
    ``forward_us_per_rod``, ``predict_us``, ``predict_us_per_rod``; ``per_rod_ratio`` maps
    ``"<family>.b<batch>"`` to forward µs per rod at max(sizes) over min(sizes).
    """
    rng = np.random.default_rng(seed)
    threads_before = th.get_num_threads()
    if threads is not None:
        th.set_num_threads(threads)
    try:
        rows, base = _time_all(sizes, repeats, batches, families, rng, window_s)
        used = th.get_num_threads()
    finally:
        th.set_num_threads(threads_before)
    per_rod = {(r["family"], r["batch"], r["n_rods"]): r["forward_us_per_rod"] for r in rows}
    ratio = {f"{f}.b{b}": per_rod[f, b, max(sizes)] / per_rod[f, b, min(sizes)]
             for f in families for b in batches}
    return {"sizes": list(sizes), "batches": list(batches), "families": list(families),
            "torch_threads": used, "n_parameters": sum(p.numel() for p in base.parameters()),
            "rows": rows, "per_rod_ratio": ratio}


def _time_all(sizes: Sequence[int], repeats: int, batches: Sequence[int],
              families: Sequence[str], rng: np.random.Generator, window_s: float
              ) -> tuple[list[dict[str, Any]], RodPolicy]:
    """The rows of :func:`run`, and the policy whose parameters every size uses."""
    def policy(n: int) -> RodPolicy:
        obs = spaces.Box(-np.inf, np.inf, (n * rod_width(2),), np.float32)
        return RodPolicy(obs, spaces.Box(-1, 1, (n,), np.float32), lambda _: 3e-4)

    base = policy(min(sizes))
    state = base.state_dict()
    rows = []
    for family in families:
        for n in sizes:
            pol = policy(n)
            pol.load_state_dict(state)  # the very same parameters on every size
            pol.set_training_mode(False)
            up = upstream(family, n, rng)
            for b in batches:
                obs = observations(up, b, rng)
                tensor = th.as_tensor(obs)

                def forward(tensor: th.Tensor = tensor, pol: RodPolicy = pol) -> th.Tensor:
                    with th.no_grad():
                        return pol._predict(tensor, deterministic=True)

                def predict(obs: np.ndarray = obs, pol: RodPolicy = pol) -> np.ndarray:
                    return pol.predict(obs, deterministic=True)[0]

                fwd, pred = (_best_us(fn, repeats, window_s) for fn in (forward, predict))
                rows.append({"family": family, "n_rods": n, "batch": b,
                             "forward_us": fwd, "forward_us_per_rod": fwd / (n * b),
                             "predict_us": pred, "predict_us_per_rod": pred / (n * b)})
    return rows, base


def markdown(result: dict[str, Any]) -> str:
    """The table of :func:`run`'s rows and the per-rod ratios."""
    lines = ["| tree | rods | batch | forward µs | forward µs/rod | predict µs | predict µs/rod |",
             "|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['family']} | {r['n_rods']} | {r['batch']} | {r['forward_us']:.1f} | "
                     f"{r['forward_us_per_rod']:.3f} | {r['predict_us']:.1f} | "
                     f"{r['predict_us_per_rod']:.3f} |")
    lo, hi = min(result["sizes"]), max(result["sizes"])
    lines.append("")
    lines.append(f"forward µs per rod, {hi} rods / {lo} rods (linear cost: ≲ 1): "
                 + ", ".join(f"{k} {v:.2f}" for k, v in result["per_rod_ratio"].items()))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point; the exit status."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.rod_policy",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="sizes 10, 100, 1000; 2 repeats")
    parser.add_argument("--out", default="-", help="JSON file ('-': none, the default)")
    args = parser.parse_args(argv)
    result = run((10, 100, 1000), 2) if args.quick else run()
    m = machine_info()
    print(f"{m['cpu']}, {m['usable_cpus']}/{m['logical_cpus']} CPUs, torch threads "
          f"{result['torch_threads']}; RodPolicy defaults, {result['n_parameters']} parameters")
    print()
    print(markdown(result))
    if args.out != "-":
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"machine": m, **result}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
