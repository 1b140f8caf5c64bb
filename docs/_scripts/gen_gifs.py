"""The GIFs of the environment pages (``docs/_static/gifs/``), made once and committed: rendering
is CPU work (about 5 s per GIF), so the build does not redo it.

For every registered id, ``<Name>.gif`` shows the analytic law
(:func:`sar_gym.baselines.analytic_controller`: the paper's law at its gains, mapped onto the
motors on joint torques) acting on ``gym.make(id, render_mode="rgb_array")`` from seed 0's
start for ``--seconds`` seconds; where a learned policy is committed
(``results/<Name>/model.zip``), ``<Name>-learned.gif`` shows it on the same episode, loaded by
``agents.evaluation.policies.PPOPolicy.load`` as ``agents.evaluate`` does (that needs the
``train`` extra; without it the learned GIFs are skipped, with a message). Where the id has
the hand-made shape cycle closed on the turn (Reorient-v0's ``shape_cycle_feedback``,
:func:`agents.evaluation.policies.analytic_names`), ``<Name>-cycle.gif`` shows it.

Frames are every ``--every``-th control step, ``--size`` pixels square, on one adaptive palette
per GIF; a GIF over ``--max-kb`` (500 KB) is made again with fewer frames (up to every
``--every`` + 2 steps), and one still over it fails the script, named.

    python docs/_scripts/gen_gifs.py                     # every id
    python docs/_scripts/gen_gifs.py --ids sar_gym/SafeFold-v0 --seconds 3
    python docs/_scripts/gen_gifs.py --ids sar_gym/Reorient-v0 --seconds 10 --only cycle
"""

from __future__ import annotations

import argparse
import inspect
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
OUT = DOCS / "_static" / "gifs"
sys.path.insert(0, str(ROOT))


def frames(env_id: str, policy: Any, seed: int, seconds: float, every: int, size: int) -> list:
    """One episode's frames (PIL images), from ``reset(seed=seed)``, while it lasts."""
    from PIL import Image

    env = gym.make(env_id, render_mode="rgb_array")
    try:
        if getattr(policy, "acts_through_env", False):  # a policy that reads the env's state
            policy = policy.bind(env)
        obs, _ = env.reset(seed=seed)
        steps = round(seconds / env.unwrapped.sar_spec.dt)
        # a policy with a clock (the shape cycle) restarts it here, also when a GIF is redone
        start = "episode_start" in inspect.signature(policy.predict).parameters
        out = []
        for k in range(steps):
            if k % every == 0:
                out.append(Image.fromarray(env.render()).resize((size, size), Image.LANCZOS))
            kwargs = {"episode_start": k == 0} if start else {}
            action, _ = policy.predict(obs, deterministic=True, **kwargs)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        return out
    finally:
        env.close()


def save_gif(images: list, path: Path, dt: float, every: int) -> int:
    """Write ``images`` as a looping GIF on one palette; its size in bytes."""
    from PIL import Image

    # one palette for the whole GIF, from every frame, so that nothing flickers between frames;
    # the octree keeps the renderer's few saturated colours (median cut washed them out)
    strip = Image.new("RGB", (images[0].width, images[0].height * len(images)))
    for i, im in enumerate(images):
        strip.paste(im, (0, i * im.height))
    palette = strip.quantize(colors=64, method=Image.Quantize.FASTOCTREE)
    quantized = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    quantized[0].save(path, save_all=True, append_images=quantized[1:],
                      duration=round(1000 * every * dt), loop=0, optimize=True)
    return path.stat().st_size


def learned_policy(env_id: str) -> Any | None:
    """The committed run of ``results/<Name>/`` for ``env_id``, or None."""
    run = ROOT / "results" / env_id.removeprefix("sar_gym/")
    if not (run / "model.zip").exists():
        return None
    try:
        from agents.evaluation.policies import PPOPolicy
    except ImportError as e:  # the train extra (torch, SB3) is missing
        print(f"skipping {run}: {e}", file=sys.stderr)
        return None
    return PPOPolicy.load(run, env_id, device="cpu")


def cycle_policy(env: Any) -> Any | None:
    """The shape cycle closed on the turn where ``env`` has it (Reorient-v0), or None: the
    study's own analytic policy of that name."""
    try:
        from agents.evaluation.policies import analytic_policies
    except ImportError as e:  # the train extra (torch, SB3) is missing
        print(f"skipping the cycle's GIF: {e}", file=sys.stderr)
        return None
    return analytic_policies(env, None).get("shape_cycle_feedback")


def main(argv: list[str] | None = None) -> int:
    import sar_gym  # noqa: F401  (registers the ids)
    from sar_gym.baselines import analytic_controller

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ids", default=None, help="comma-separated ids (default: every sar_gym id)")
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--every", type=int, default=3, help="a frame every N control steps")
    p.add_argument("--size", type=int, default=224)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-kb", type=float, default=500.0)
    p.add_argument("--no-learned", action="store_true", help="the analytic law's GIFs only")
    p.add_argument("--only", default=None, choices=("law", "learned", "cycle"),
                   help="make only this id's GIF of that kind")
    args = p.parse_args(argv)
    ids = (args.ids.split(",") if args.ids
           else [i for i in gym.registry if i.startswith("sar_gym/")])
    OUT.mkdir(parents=True, exist_ok=True)
    too_big = []
    for env_id in ids:
        name = env_id.removeprefix("sar_gym/")
        probe = gym.make(env_id)
        dt = probe.unwrapped.sar_spec.dt
        policies = {name: analytic_controller(probe)}
        learned = None if args.no_learned else learned_policy(env_id)
        if learned is not None:
            policies[f"{name}-learned"] = learned
        cycle = cycle_policy(probe)
        if cycle is not None:
            policies[f"{name}-cycle"] = cycle
        if args.only is not None:
            stem = name if args.only == "law" else f"{name}-{args.only}"
            policies = {k: v for k, v in policies.items() if k == stem}
        for stem, policy in policies.items():
            path = OUT / f"{stem}.gif"
            for every in range(args.every, args.every + 3):  # fewer frames until it fits
                images = frames(env_id, policy, args.seed, args.seconds, every, args.size)
                size = save_gif(images, path, dt, every)
                if size <= args.max_kb * 1024:
                    break
            print(f"{path.relative_to(ROOT)}: {len(images)} frames (every {every} steps), "
                  f"{size / 1024:.0f} KB")
            if size > args.max_kb * 1024:
                too_big.append(f"{path.name} ({size / 1024:.0f} KB)")
        probe.close()
    if too_big:
        print(f"over {args.max_kb:g} KB: {', '.join(too_big)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
