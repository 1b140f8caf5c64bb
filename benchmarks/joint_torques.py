"""What joint-torque actuation (issue 22) costs: the env step with ``action_mode="joint_torque"``
against the same task with tangential thrust, timed in the same run.

* ``joint_torques.FiveLink-v0``: ``sar_gym/FiveLink-v0`` stepped with joint torques (a motor at
  every joint: 4, the free root's first rod has none) vs tangential inputs (one per rod):
  sar_gym = µs per step with torques, peer = tangential, ratio = torques / tangential, target
  <= 1.2;
* ``joint_torques.FiveLink3D-v0``: the same in space (two numbers per motor on the rod's frame),
  no target.

Both envs of a row step pre-sampled actions of their own spaces
(:class:`benchmarks.env_step.Stepper`) with their windows alternating
(:func:`benchmarks.harness.interleave`); the figures are the best window's µs per step with the
resets taken out (every window and the medians are in ``details``).
"""

from __future__ import annotations

from benchmarks.env_step import Stepper, _summary
from benchmarks.harness import Row, Target, interleave

SIZES = {True: (2000, 5, 300), False: (5000, 7, 1000)}
ROWS = (("sar_gym/FiveLink-v0", 1.2), ("sar_gym/FiveLink3D-v0", None))


def run(quick: bool) -> list[Row]:
    """One row per id of :data:`ROWS`."""
    steps, repeat, warmup = SIZES[quick]
    rows = []
    for env_id, target in ROWS:
        torque = Stepper(env_id, steps, warmup, action_mode="joint_torque")
        thrust = Stepper(env_id, steps, warmup)
        results = interleave([torque.window, thrust.window], repeat)
        details = {"joint_torque": _summary(results[0], torque.env),
                   "tangential": _summary(results[1], thrust.env), "steps": steps}
        best = details["joint_torque"]["us_per_step"]["best"]
        peer = details["tangential"]["us_per_step"]["best"]
        name = env_id.split("/")[1]
        rows.append(Row(f"joint_torques.{name}", f"`{name}` step: joint torques vs tangential",
                        "us", best, peer, best / peer, "torques/tangential",
                        None if target is None else Target("ratio", "<=", target),
                        details=details))
        for s in (torque, thrust):
            s.env.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.joint_torques [--quick] [--repeat K] [--out FILE.json]``."""
    from benchmarks import harness

    return harness.module_main("benchmarks.joint_torques", "joint_torques",
                               "results/joint_torques.json", __doc__.split("\n\n")[0],
                               "shorter windows", argv)


if __name__ == "__main__":
    import sys

    sys.exit(main())
