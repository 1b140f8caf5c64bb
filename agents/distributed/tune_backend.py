"""The study's trials as Ray Tune trials: ``python -m agents.study ... --backend ray``.

    python -m agents.study --env sar_gym/TwoLink-v0 --seeds 5 --backend ray --out runs/study
    ray start --head --port 6379                      # on a cluster: a head node, then workers
    python -m agents.study ... --backend ray --address HEAD:6379

One Tune trial per (variant, seed), each running the very :func:`agents.studies.trials.run_trial`
the ``sequential`` backend runs, so a trial's numbers do not depend on the backend (a trial is a
pure function of env, variant, seed and config). Without ``--address`` Ray starts in this process
(the embedded default); with one, the same code submits to that cluster.

| | |
|---|---|
| resources | each trial asks for :data:`CPUS_PER_TRIAL` CPUs (``--cpus-per-trial``); Tune runs as |
| | many at once as the cluster holds, or ``--jobs`` |
| checkpoints | every checkpoint train.py writes (:mod:`agents.training.resume`) is reported to |
| | Tune, which keeps the newest :data:`KEEP` under ``DIR/ray/`` |
| failures | a trial that dies (train.py killed, a node lost) is retried, up to |
| | :data:`MAX_FAILURES` times (Tune's ``FailureConfig``), from Tune's last checkpoint, |
| | and goes on bit for bit |
| results | each trial writes ``DIR/trials/<variant>-s<seed>/`` as in the sequential backend; the |
| | study then reads them. ``DIR`` must be on a filesystem every node sees |
| threads | one per trial (:data:`agents.studies.trials.THREAD_ENV`), whatever |
| | ``--cpus-per-trial`` reserves: Ray would set ``OMP_NUM_THREADS`` to it, and the last digits |
| | with it |
| ``--address`` | probed first (:func:`check_address`): no Ray head answering there within |
| | :data:`CONNECT_S` is a :class:`ClusterUnreachable` naming it, not ``ray.init``'s |
| | silent retries (20 of ~40 s each) |

Ray is the ``[distributed]`` extra: ``pip install -e ".[distributed]"``.
"""

from __future__ import annotations

import json
import shutil
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.studies.trials import TrialConfig, run_trial, trial_name
from agents.training.resume import CHECKPOINTS, PREFIX, RUN_FILE

CPUS_PER_TRIAL = 1  # train.py runs one torch thread and one compiled step
MAX_FAILURES = 2
KEEP = 2
EXPERIMENT = "trials"  # DIR/ray/trials/: Tune's experiment state and checkpoints
CONNECT_S = 5.0  # how long --address has to accept a connection
RETRY_S = 0.5  # between two tries, while a head may be starting


class ClusterUnreachable(ConnectionError):
    """No Ray cluster answers at the ``--address`` given."""


def _gcs_endpoint(address: str) -> tuple[str, int] | None:
    """The (host, port) ``ray.init(address)`` connects to, or None where it starts a local
    Ray (``"local"``; ``"auto"`` with no cluster recorded). A local host name becomes this
    node's IP, as Ray itself does (``ray._private.services.canonicalize_bootstrap_address``,
    Ray 2.x); ``ray://`` (Ray Client) is taken as written."""
    from ray._common.network_utils import parse_address
    from ray._private.services import canonicalize_bootstrap_address

    if address.startswith("ray://"):
        target: str | None = address[len("ray://"):]
    else:
        try:
            target = canonicalize_bootstrap_address(address)
        except ConnectionError as e:  # "auto" with nothing to find
            raise ClusterUnreachable(f"no Ray cluster found for --address {address}: {e}; "
                                     "start one with `ray start --head`") from e
        except ValueError as e:  # not HOST:PORT
            raise ValueError(f"--address {address}: {e}") from e
    if target is None:
        return None
    parsed = parse_address(target)
    if parsed is None or not parsed[1].isdigit():
        raise ValueError(f"--address {address} is not HOST:PORT")
    return parsed[0], int(parsed[1])


def check_address(address: str, timeout: float = CONNECT_S) -> None:
    """Raise :class:`ClusterUnreachable` (one line, naming ``address`` and how to start a
    head) unless a TCP connection to its Ray head opens within ``timeout`` s. ``ray.init``
    itself retries 20 times, ~40 s each, printing nothing to the study's user."""
    endpoint = _gcs_endpoint(address)
    if endpoint is None:
        return
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection(endpoint, timeout=max(0.1, deadline - time.monotonic())):
                return
        except OSError as e:
            if time.monotonic() + RETRY_S >= deadline:
                host, port = endpoint
                shown = address if address == f"{host}:{port}" else f"{address} ({host}:{port})"
                start = ("ray start --head" if address.startswith("ray://")
                         else f"ray start --head --port={port}")
                raise ClusterUnreachable(
                    f"no Ray cluster answers at --address {shown} after {timeout:g} s "
                    f"({e.strerror or e}); start its head there with `{start}`, or leave "
                    "--address out for a local Ray") from e
            time.sleep(RETRY_S)


def _restore(checkpoint: Any, folder: Path) -> None:
    """Put Tune's checkpoint back into the trial folder, where train.py --resume finds it."""
    with checkpoint.as_directory() as d:
        steps = json.loads((Path(d) / RUN_FILE).read_text())["timesteps"]
        dest = folder / CHECKPOINTS / f"{PREFIX}{steps}"
        if not (dest / RUN_FILE).is_file():
            shutil.rmtree(dest, ignore_errors=True)
            shutil.copytree(d, dest)


def trainable(params: dict[str, Any]) -> None:
    """One trial, as a Tune function trainable: ``params`` holds ``env_id``, ``config`` (a
    :class:`TrialConfig`) and ``trial`` ((variant, seed), the grid's axis)."""
    from ray import tune

    env_id, config = params["env_id"], params["config"]
    variant, seed = params["trial"]
    folder = Path(config.out) / "trials" / trial_name(variant, seed)
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:  # a retry: go on from Tune's copy
        _restore(checkpoint, folder)

    def report(path: Path) -> None:
        steps = json.loads((path / RUN_FILE).read_text())["timesteps"]
        tune.report({"timesteps": steps, "done": False},
                    checkpoint=tune.Checkpoint.from_directory(str(path)))

    record = run_trial(env_id, variant, seed, config, on_checkpoint=report)
    nominal = record["conditions"].get("nominal", next(iter(record["conditions"].values())))
    tune.report({"timesteps": config.total_timesteps, "done": True,
                 "rms_edge_error": sum(nominal["rms_edge_error"]) / len(nominal["rms_edge_error"])})


def run_trials(env_id: str, variants: Sequence[str], seeds: Sequence[int], config: TrialConfig,
               jobs: int | None = None, address: str | None = None,
               cpus_per_trial: float = CPUS_PER_TRIAL) -> dict[tuple[str, int], dict[str, Any]]:
    """Every (variant, seed) trial on Ray Tune (local Ray without ``address``); returns the
    records as :func:`agents.studies.trials.run_trials` does.

    Raises:
        ImportError: without Ray (the ``[distributed]`` extra).
        ClusterUnreachable: no Ray cluster answers at ``address`` (:func:`check_address`).
        RuntimeError: naming the trials that failed after their retries.
    """
    try:
        import ray
        from ray import tune
    except ImportError as e:
        raise ImportError('--backend ray needs Ray: pip install -e ".[distributed]"') from e

    started = not ray.is_initialized()
    if started:
        if address is not None:
            check_address(address)
        try:
            ray.init(address=address, include_dashboard=False, configure_logging=False,
                     log_to_driver=False)
        except ConnectionError as e:  # it answered, but is no Ray head we may join
            raise ClusterUnreachable(f"--address {address}: {e}") from e
    out = Path(config.out)
    grid = [[v, int(s)] for v in variants for s in seeds]
    tuner = tune.Tuner(
        tune.with_resources(trainable, {"cpu": cpus_per_trial}),
        param_space={"env_id": env_id, "config": config, "trial": tune.grid_search(grid)},
        # reuse_actors: a worker that has imported torch, SB3 and sar_gym runs the next trial
        tune_config=tune.TuneConfig(max_concurrent_trials=jobs or None, reuse_actors=True),
        run_config=tune.RunConfig(
            name=EXPERIMENT, storage_path=str((out / "ray").resolve()), verbose=1,
            failure_config=tune.FailureConfig(max_failures=MAX_FAILURES),
            checkpoint_config=tune.CheckpointConfig(num_to_keep=KEEP)))
    try:
        results = tuner.fit()
    finally:
        if started:  # the Ray this call started; one the caller started stays up
            ray.shutdown()
    failed = [f"{trial_name(*r.config['trial'])}: {r.error}" for r in results if r.error]
    if failed:
        raise RuntimeError(f"{len(failed)} trial(s) failed after {MAX_FAILURES} retries:\n"
                           + "\n".join(failed))
    # every trial wrote its record; run_trial reads it back (it recomputes nothing)
    return {(v, int(s)): run_trial(env_id, v, int(s), config) for v, s in grid}
