"""One trial of a study: :func:`run_trial` (env, variant, seed, config) -> dict, a pure function
of its arguments (the next issues fan trials out on a cluster).

It runs ``train.py --variant V --seed S --resume`` in its own process into
``DIR/trials/<variant>-s<seed>/``, then evaluates the saved model under every preset of the
config's conditions on the same held-out episodes (seeds ``EVAL_SEED + i``) and writes
``conditions.json`` there. A trial folder whose ``conditions.json`` records the same trial is
reused; a trial killed mid-training goes on from its newest checkpoint, bit for bit
(:mod:`agents.training.resume`). :func:`run_trials` runs trials in a pool of processes (the
``sequential`` backend; :mod:`agents.distributed.tune_backend` runs the same :func:`run_trial` on
Ray Tune).

On an env that checks collisions (issue 20) the study sets the config's ``cost_limit``: train.py
gets ``--cost-limit`` for the variants that train against it (:data:`COST_LIMITED`), and it is
part of those trials' identity only; a config without one (collisions off) defines the very
trials it did before, so the committed studies' trials are reused as they are.

Every trial runs under the same thread settings, whatever process hosts it (:data:`THREAD_ENV`
for train.py, :data:`THREADS` torch threads for the evaluation, recorded as the record's
``threads``): a host's own count would otherwise decide the summation order of torch's CPU
matmul for some batch sizes (the episodes are one batch), hence the last digits of the scores.
Ray sets ``OMP_NUM_THREADS`` to a trial's CPUs in its workers, and torch takes its threads from
it; a plain process takes one per core.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from agents import progress as pg
from agents.evaluation.comparison import (
    compare_conditions,
    per_episode,
    presets,
)
from agents.seeds import EVAL_SEED
from agents.studies.aggregate import score_metric, time_to_beat
from agents.training.artifacts import REPO, portable_path
from agents.training.resume import CHECKPOINTS, PREFIX, latest

TRIAL_FILE = "conditions.json"
STARTED_FILE = "started.json"  # the trial whose training the folder's checkpoints belong to
PID_FILE = "train.pid"  # while train.py runs: its process id
POLL_S = 1.0  # how often a running trial looks for a new checkpoint
THREADS = 1  # every thread pool of a trial: one core per trial, on every backend
# train.py's environment, over the host's: the OpenMP, MKL and OpenBLAS pools (train.py sets
# torch's intra-op threads itself, to 1)
THREAD_ENV = {"OMP_NUM_THREADS": str(THREADS), "MKL_NUM_THREADS": str(THREADS),
              "OPENBLAS_NUM_THREADS": str(THREADS)}
# The learned variants whose training reads the cost limit (PPO-Lagrangian's multiplier rises
# while the rollouts' mean episode cost is above it); the others ignore it.
COST_LIMITED = ("ppo_lagrangian",)


@dataclass(frozen=True)
class TrialConfig:
    """What every trial of a study shares. ``out`` is the study folder (trials go to
    ``out/trials/<variant>-s<seed>``); the rest defines the trial (see :meth:`key`)."""

    out: str
    total_timesteps: int
    episodes: int = 50
    conditions: tuple[str, ...] = ("nominal",)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    n_envs: int | None = None
    eval_freq: int | None = None
    eval_seed: int = EVAL_SEED
    hyperparams: str | None = None  # train.py --config; None: hyperparams/ppo.yml
    tuned_gains: dict[str, float] = field(default_factory=dict)  # {"kc", "kv"}: train.py skips
    # its own (seeded, so identical) gain search when the study has run it once
    cost_limit: float | None = None  # train.py --cost-limit (COST_LIMITED); None: collisions off

    def presets(self) -> dict[str, dict[str, Any]]:
        """The conditions by name, with their kwargs (:data:`sar_gym.conditions.CONDITIONS`)."""
        known = presets()
        return {c: known[c] for c in self.conditions}

    def key(self) -> dict[str, Any]:
        """Everything but ``out``: what a reused trial must match (JSON-safe; the conditions
        with their kwargs, so that a changed preset is not mistaken for the old one)."""
        k = {f: v for f, v in asdict(self).items() if f != "out"}
        if k["cost_limit"] is None:  # the key of a study without costs is as it always was
            del k["cost_limit"]
        k["conditions"] = self.presets()
        if self.hyperparams is not None:
            k["hyperparams"] = portable_path(self.hyperparams, self.out)
        return json.loads(json.dumps(k, default=list))


def trial_name(variant: str, seed: int) -> str:
    return f"{variant}-s{seed}"


def trial_spec(env_id: str, variant: str, seed: int, config: TrialConfig) -> dict[str, Any]:
    """The identity of a trial, as recorded in its ``conditions.json`` (the cost limit only for
    a variant of :data:`COST_LIMITED`)."""
    key = config.key()
    if variant not in COST_LIMITED:
        key.pop("cost_limit", None)
    return {"env_id": env_id, "variant": variant, "seed": int(seed), **key}


def train_command(env_id: str, variant: str, seed: int, config: TrialConfig,
                  folder: Path) -> list[str]:
    """The train.py command line of one trial."""
    cmd = [sys.executable, str(REPO / "train.py"), "--env", env_id, "--variant", variant,
           "--seed", str(seed), "--total-timesteps", str(config.total_timesteps),
           "--out", _shown(folder), "--eval-episodes", str(config.episodes), "--no-gifs",
           "--no-progress-bar", "--resume"]
    for flag, value in (("--n-envs", config.n_envs), ("--eval-freq", config.eval_freq),
                        ("--config", config.hyperparams)):
        if value is not None:
            cmd += [flag, str(value)]
    if config.env_kwargs:
        cmd += ["--env-kwargs", json.dumps(config.env_kwargs)]
    if config.tuned_gains:
        cmd += ["--tuned-gains", json.dumps(config.tuned_gains)]
    if config.cost_limit is not None and variant in COST_LIMITED:
        cmd += ["--cost-limit", repr(float(config.cost_limit))]
    return cmd


def _shown(folder: Path) -> str:
    """``folder`` relative to the repository (train.py runs there) when inside it, so that the
    trial's log holds no absolute path of this machine."""
    folder = Path(folder).resolve()
    return folder.relative_to(REPO).as_posix() if folder.is_relative_to(REPO) else str(folder)


def thread_settings(eval_torch_threads: int = THREADS) -> dict[str, Any]:
    """What a trial's record holds as ``threads``: the environment train.py ran under and
    the torch threads the evaluation ran with."""
    return {"train_env": dict(THREAD_ENV), "eval_torch_threads": eval_torch_threads}


@contextmanager
def pinned_threads() -> Iterator[dict[str, Any]]:
    """torch at :data:`THREADS` intra-op threads inside (its MKL and OpenMP pools), as the
    caller had it after; yields :func:`thread_settings` as found inside."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(THREADS)
    try:
        yield thread_settings(torch.get_num_threads())
    finally:
        torch.set_num_threads(before)


def _trained(folder: Path, spec: dict[str, Any]) -> bool:
    marker = folder / "trial.json"
    return ((folder / "model.zip").is_file() and (folder / "report.json").is_file()
            and marker.is_file() and json.loads(marker.read_text()) == spec)


def _train(cmd: list[str], folder: Path, on_checkpoint: Callable[[Path], None] | None,
           bar: pg.Bar | None = None) -> int:
    """Run train.py; hand each new checkpoint to ``on_checkpoint`` as it appears (Tune's
    report), and count its steps on ``bar`` (:mod:`agents.progress`). Returns its exit
    status."""
    seen = latest(folder)
    with open(folder / "train.log", "a") as log:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                env={**os.environ, **THREAD_ENV})
        pid = folder / PID_FILE  # for whoever must stop this trial's training
        pid.write_text(str(proc.pid))
        try:
            while proc.poll() is None:
                time.sleep(POLL_S)
                newest = latest(folder)
                if bar is not None and newest is not None:
                    bar.update(int(newest.name[len(PREFIX):]) - bar.n)
                if on_checkpoint is not None and newest is not None and newest != seen:
                    seen = newest
                    on_checkpoint(newest)
        finally:  # a trial that is stopped takes its training with it
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            pid.unlink(missing_ok=True)
    return proc.returncode


def run_trial(env_id: str, variant: str, seed: int, config: TrialConfig,
              on_checkpoint: Callable[[Path], None] | None = None) -> dict[str, Any]:
    """Train (train.py, its own process) and evaluate one (variant, seed) under every preset of
    ``config.conditions``; returns what ``conditions.json`` holds (reused when it is there).

    Training goes on from the folder's newest checkpoint of the same trial (a trial killed
    mid-run); ``on_checkpoint(folder)`` is called with each new one. Both run under
    :func:`thread_settings` (a record of other settings, or of none, is evaluated again)."""
    from agents.evaluation.episodes import make_eval_env
    from agents.evaluation.policies import PPOPolicy, analytic_names

    spec = trial_spec(env_id, variant, seed, config)
    name = trial_name(variant, seed)
    folder = Path(config.out) / "trials" / name
    done = folder / TRIAL_FILE
    if done.is_file():
        record = json.loads(done.read_text())
        if record.get("trial") == spec and record.get("threads") == thread_settings():
            pg.phase(f"trial {name}: done before, reused ({done})")
            return record
    if not _trained(folder, spec):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "trial.json").unlink(missing_ok=True)
        started = folder / STARTED_FILE
        if not started.is_file() or json.loads(started.read_text()) != spec:
            shutil.rmtree(folder / CHECKPOINTS, ignore_errors=True)  # another trial's
            (folder / "train.log").unlink(missing_ok=True)
            started.write_text(json.dumps(spec, indent=2))
        pg.phase(f"trial {name}: training {config.total_timesteps} steps (train.py, its log in "
                 f"{folder / 'train.log'}; the count moves at each checkpoint)")
        with pg.bar(config.total_timesteps, f"{name} training", unit="step") as bar:
            rc = _train(train_command(env_id, variant, seed, config, folder), folder,
                        on_checkpoint, bar)
            if rc == 0:  # its last steps end with no checkpoint of their own
                bar.update(bar.total - bar.n)
        if rc != 0:
            tail = (folder / "train.log").read_text()[-2000:]
            raise RuntimeError(f"train.py failed for {trial_name(variant, seed)} (exit {rc}); "
                               f"its log ends:\n{tail}")
        (folder / "trial.json").write_text(json.dumps(spec, indent=2))
    train_meta = json.loads((folder / "report.json").read_text()).get("meta", {})
    pg.phase(f"trial {name}: evaluating")
    with pinned_threads() as threads:
        policy = PPOPolicy.load(folder, env_id, device="cpu",
                                env_kwargs=config.env_kwargs or None)
        _, runs = compare_conditions(env_id, {variant: policy}, config.presets(),
                                     config.episodes, config.eval_seed, config.env_kwargs or None)
    training = train_meta.get("training", {})
    curve = train_meta.get("learning_curve", {})
    # the paper-gain law of this actuation (on joint torques the mapped law), by the env's score
    probe = make_eval_env(env_id, 1, config.env_kwargs or None)
    paper = analytic_names(probe).paper
    probe.close()
    record = {"trial": spec, "folder": f"trials/{trial_name(variant, seed)}",
              "conditions": {c: by[variant] for c, by in per_episode(runs).items()},
              "training": training, "learning_curve": curve,
              "time_to_beat_paper": time_to_beat(curve, training, paper,
                                                 score_metric(env_id)),
              "tuned_gains": train_meta.get("tuned_gains"), "threads": threads}
    done.write_text(json.dumps(record, indent=2))
    return record


def _init_worker() -> None:
    import torch

    torch.set_num_threads(THREADS)  # one core per trial (run_trial pins its own part anyway)
    pg.silence()  # the parent shows the trials' progress


def _run(job: tuple[str, str, int, TrialConfig]) -> dict[str, Any]:
    return run_trial(*job)


def run_trials(env_id: str, variants: Sequence[str], seeds: Sequence[int], config: TrialConfig,
               jobs: int = 1) -> dict[tuple[str, int], dict[str, Any]]:
    """Every (variant, seed) trial, ``jobs`` at a time (in this process when ``jobs`` is 1)."""
    todo = [(env_id, v, s, config) for v in variants for s in seeds]
    pg.phase(f"trials: {len(todo)} ({len(variants)} variants x {len(seeds)} seeds), "
             f"{max(jobs, 1)} at a time, each trained by train.py in its own process")
    if jobs <= 1:
        results = []
        for k, job in enumerate(todo, 1):
            pg.phase(f"trial {k}/{len(todo)}: {trial_name(job[1], job[2])}")
            results.append(_run(job))
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"),
                                 initializer=_init_worker) as pool, \
                pg.bar(len(todo), "trials", unit="trial") as bar:
            futures = [pool.submit(_run, job) for job in todo]
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                bar.update(len(finished))
            results = [f.result() for f in futures]
    return {(job[1], job[2]): r for job, r in zip(todo, results, strict=True)}


