"""Policies behind one interface: ``predict(raw_obs) -> (actions, None)`` on un-normalised obs.

The evaluation harness steps the raw environment, so every policy sees the same observations:
the analytic controllers read them directly, and a trained PPO model sees them through the
VecNormalize statistics it was trained with (and, for the residual option, adds its correction
to the paper's controller). On an env that checks collisions (issue 20) the analytic policies
include ``safety_filter``: the CBF-QP filter (:class:`sar_gym.safety_filter.SafetyFilter`) with
the paper's law, at the paper's gains, as its nominal controller; a PPO run trained behind the
filter (``ppo_shielded``: a ``shield`` in its ``policy.json``) acts through it too. Both read
the state of the env they act on, so they are ``acts_through_env`` policies:
:func:`agents.evaluation.episodes.bind_policy` binds them (``bind(env)``) to each single env they
act on. A ``ppo_balanced`` run (a ``balance`` in its ``policy.json``; issue 22) acts through
the LQR's catch, which reads only the observation.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from agents.training.artifacts import (
    META_FILE,
    VECNORMALIZE_FILE,
    ModelEnvMismatch,
    SavedRun,
    find_run,
)
from agents.training.balance import Catch
from agents.training.residual import Residual
from sar_gym.baselines import analytic_controller
from sar_gym.envs.spec import SARSpec

# The analytic policies' names by actuation: the paper's law on the rods' thrust, and on joint
# torques (issue 22) the law mapped onto the motors and, on a held root, computed torque.
PAPER_NAMES = ("baseline", "baseline_tuned")
TORQUE_NAMES = ("torque_mapped", "torque_mapped_tuned", "computed_torque", "shape_cycle",
                "shape_cycle_feedback")
CYCLE_NAMES = ("shape_cycle", "shape_cycle_feedback")  # no gains to tune
POLICY_NAMES = ("ppo", *PAPER_NAMES, "safety_filter", *TORQUE_NAMES)


class PPOPolicy:
    """A trained PPO model acting on raw observations.

    Args:
        model: the SB3 PPO model.
        vecnormalize: the VecNormalize it was trained under (its observation statistics are
            applied, never updated); None: the model saw raw observations.
        residual: the baseline it corrects, for the residual option.
        shield: ``ppo_shielded``'s CBF-QP filter settings (it acts through its env's state).
        balance: ``ppo_balanced``'s catch (:class:`agents.training.balance.Catch`), applied
            last, after the residual (the training env's order where it trains through it).
    """

    def __init__(self, model: PPO, vecnormalize: VecNormalize | None = None,
                 residual: Residual | None = None, shield: dict[str, Any] | None = None,
                 balance: Catch | None = None) -> None:
        self.model = model
        self.vecnormalize = vecnormalize
        self.residual = residual
        self.shield = shield
        self.balance = balance

    @property
    def acts_through_env(self) -> bool:
        """A shielded run's actions go through the filter, which reads its env's state."""
        return self.shield is not None

    def bind(self, env: Any) -> Any:
        """The run as it acts on the single env ``env``: behind the CBF-QP filter with the
        run's ``shield`` settings, this policy (unshielded) as its nominal one."""
        if self.shield is None:
            return self
        return safety_filter_policy(env, PPOPolicy(self.model, self.vecnormalize, self.residual,
                                                   balance=self.balance), **self.shield)

    def normalize(self, obs: NDArray) -> NDArray[np.float32]:
        if self.vecnormalize is None:
            return np.asarray(obs, dtype=np.float32)
        return np.asarray(self.vecnormalize.normalize_obs(obs), dtype=np.float32)

    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        if self.shield is not None:
            raise ValueError("a shielded PPO run acts through its env's state: bind(env) it "
                             "first (agents.evaluation.episodes.bind_policy)")
        a, _ = self.model.predict(self.normalize(observation), deterministic=deterministic)
        if self.residual is not None:
            a = self.residual.action(observation, a)
        if self.balance is not None:
            a = self.balance.action(observation, a)
        return np.asarray(a, dtype=np.float32), None

    @classmethod
    def load(cls, path: str | Path | SavedRun, env_id: str, device: str = "auto",
             env_kwargs: dict[str, Any] | None = None) -> PPOPolicy:
        """The run at ``path`` (``DIR``, ``DIR/model.zip`` or ``DIR/model``) for ``env_id``:
        ``model.zip`` with the ``vecnormalize.pkl`` and ``policy.json`` beside it.

        Raises FileNotFoundError for a missing model (or a missing ``vecnormalize.pkl`` of a
        run that normalised its observations), ModelEnvMismatch for a model of another env (by
        ``policy.json``'s ``env_id``, or by the spaces where it has none) and ValueError, naming
        the file, for a file that is not a saved model.
        """
        run = path if isinstance(path, SavedRun) else find_run(path)
        run.check_env(env_id)
        probe = gym.make(env_id, **run.env_kwargs(env_kwargs))
        if run.per_rod:  # trained on any tree, it acts on this one (agents/training/rod_policy.py)
            from agents.training.rod_policy import load_rod_model

            try:
                model = load_rod_model(run.model, probe, device=device)
            except ValueError as e:
                raise ModelEnvMismatch(str(e)) from e
            residual = Residual(probe, run.residual) if run.residual is not None else None
            return cls(model, None, residual, _shield(run), _balance(run, probe))
        if run.vecnormalize is None and run.norm_obs:  # raw observations would be silently wrong
            raise FileNotFoundError(
                f"{run.folder / VECNORMALIZE_FILE} is missing: the model was trained on "
                f"normalised observations (norm_obs in its {META_FILE}), so it cannot be "
                f"evaluated without them; copy {VECNORMALIZE_FILE} from its training run")
        try:
            model = PPO.load(run.model, device=device)
        except (ValueError, KeyError, AssertionError, RuntimeError, EOFError,
                pickle.UnpicklingError, zipfile.BadZipFile) as e:  # what SB3's loader raises
            raise ValueError(f"{run.model} is not a model saved by SB3's PPO.save "
                             f"({type(e).__name__}: {' '.join(str(e).split())})") from e
        _check_fits(run, env_id, model, probe)
        vn = None
        if run.vecnormalize is not None:
            try:  # SB3's own loader, on a one-env venv of the env's spaces
                vn = VecNormalize.load(str(run.vecnormalize), DummyVecEnv([lambda: probe]))
            except AssertionError as e:
                raise ModelEnvMismatch(f"{run.vecnormalize} does not fit {env_id}: {e}") from e
            except (pickle.UnpicklingError, EOFError, ValueError) as e:
                raise ValueError(f"{run.vecnormalize} is not VecNormalize's save "
                                 f"({type(e).__name__}: {e})") from e
            vn.training = False
        residual = Residual(probe, run.residual) if run.residual is not None else None
        return cls(model, vn, residual, _shield(run), _balance(run, probe))


def _run_settings(run: SavedRun, key: str, variant: str, default: Any, what: str
                  ) -> dict[str, Any] | None:
    """A run's ``policy.json`` settings object ``key``, or for a run of ``variant`` without one
    ``default()``, the variant's own; None for any other run. ValueError naming the file if the
    value is not an object (of ``what``)."""
    value = run.meta.get(key)
    if value is None and run.meta.get("variant") == variant:
        value = default()
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ValueError(f"{run.folder / META_FILE}: {key} must be an object of {what}, "
                         f"got {value!r}")
    return dict(value)


def _shield(run: SavedRun) -> dict[str, Any] | None:
    """The filter settings a ``ppo_shielded`` run trained behind: its ``policy.json``'s
    ``shield``, or the variant's (:data:`agents.training.variants.SHIELD`)."""
    from agents.training import variants

    return _run_settings(run, "shield", "ppo_shielded", lambda: variants.SHIELD,
                         "SafetyFilter settings")


def _balance(run: SavedRun, env: Any) -> Catch | None:
    """The LQR catch a ``ppo_balanced`` run acts through, bound to ``env``: its
    ``policy.json``'s ``balance``, or the variant's (:data:`agents.training.variants.BALANCE`);
    a bad setting is a ValueError naming the file."""
    from agents.training import variants

    balance = _run_settings(run, "balance", "ppo_balanced", lambda: variants.BALANCE,
                            "the catch's settings")
    if balance is None:
        return None
    try:
        return Catch(env, balance)
    except ValueError as e:
        raise ValueError(f"{run.folder / META_FILE}: {e}") from e


def _check_fits(run: SavedRun, env_id: str, model: PPO, env: gym.Env) -> None:
    """ModelEnvMismatch unless the model's spaces have the env's shapes."""
    for what, mine, theirs in (("observations", model.observation_space, env.observation_space),
                               ("actions", model.action_space, env.action_space)):
        if mine.shape != theirs.shape:
            raise ModelEnvMismatch(f"{run.model} was trained on {what} of shape {mine.shape}; "
                                   f"{env_id} has {what} of shape {theirs.shape}")


def baseline_policy(env: Any, kc: float | None = None, kv: float | None = None) -> Any:
    """The paper's decentralized controller (kc, kv default to the paper's gains); on joint
    torques the law mapped onto the motors (:func:`sar_gym.baselines.analytic_controller`)."""
    return analytic_controller(env, kc=kc, kv=kv)


def checks_collisions(env: Any) -> bool:
    """Whether ``env`` (any face, wrapped or not) checks collisions: its ``collisions`` mode is
    not ``"off"`` (so its ``info`` has ``cost``): the env's ``collisions``, or its config's (the
    vector env's)."""
    env = getattr(env, "unwrapped", env)
    mode = getattr(env, "collisions", None) or getattr(getattr(env, "config", None),
                                                       "collisions", "off")
    return mode != "off"


def safety_filter_policy(env: Any, nominal: Any = None, **settings: Any) -> Any:
    """The CBF-QP safety filter on the single env ``env`` around ``nominal`` (None: the paper's
    law at the scenario's, the paper's, gains), with SafetyFilter's ``settings``. Imported here,
    so that the rest runs without the ``[safety]`` extra."""
    from sar_gym.safety_filter import SafetyFilter

    return SafetyFilter(env, nominal=nominal, **settings)


class SafetyFilterPolicy:
    """``safety_filter`` for the evaluation harness: the CBF-QP filter around ``nominal`` (None:
    the paper's law), made for each single env it acts on (:meth:`bind`), since it reads that
    env's state. Its module is imported on construction, so a missing ``[safety]`` extra shows
    before anything runs."""

    acts_through_env = True

    def __init__(self, nominal: Any = None, **settings: Any) -> None:
        import sar_gym.safety_filter  # noqa: F401  (qpsolvers and its solvers, now)

        self.nominal = nominal
        self.settings = settings

    def bind(self, env: Any) -> Any:
        """The filter acting on ``env`` (a single sar_gym env)."""
        return safety_filter_policy(env, self.nominal, **self.settings)

    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        raise ValueError("safety_filter acts through its env's state: bind(env) it first "
                         "(agents.evaluation.episodes.bind_policy)")


@dataclass(frozen=True)
class AnalyticNames:
    """The analytic policies' names on one env (:func:`analytic_names`).

    Attributes:
        paper: the analytic law at the scenario's (the paper's) gains: what a run's time to beat
            the paper is measured against.
        tuned: the same law at the tuned gains (:mod:`agents.evaluation.tuning`): the study's
            reference for P(improvement).
        extra: the other analytic laws the env admits: ``computed_torque`` on joint torques at
            a pinned or railed root, at the tuned gains; ``shape_cycle`` and
            ``shape_cycle_feedback`` on Reorient, the hand-made cycle of
            :mod:`sar_gym.shape_cycle`, open and closed loop, which have no gains to tune.
        joint_torque: whether the env's action is joint torques.
    """

    paper: str
    tuned: str
    extra: tuple[str, ...] = ()
    joint_torque: bool = False

    @property
    def names(self) -> tuple[str, ...]:
        """Every analytic name but ``safety_filter``: paper, tuned, then the extra ones."""
        return (self.paper, self.tuned, *self.extra)

    @property
    def needs_tuning(self) -> tuple[str, ...]:
        """The names whose policy is built at the tuned gains."""
        return (self.tuned, *(e for e in self.extra if e not in CYCLE_NAMES))


def _spec(env: Any) -> SARSpec:
    spec = env if isinstance(env, SARSpec) else getattr(getattr(env, "unwrapped", env),
                                                        "sar_spec", None)
    if not isinstance(spec, SARSpec):
        raise ValueError(f"expected a sar_gym environment (or its SARSpec), got {env!r}")
    return spec


def analytic_names(env: Any) -> AnalyticNames:
    """The analytic policies' names on ``env`` (any face, wrapped or not, or its ``SARSpec``).

    On the rods' thrust (tangential or projected actions): ``baseline`` and ``baseline_tuned``,
    the paper's law at the paper's and at the tuned gains, as always. On joint torques
    (``action_mode="joint_torque"``, issue 22): ``torque_mapped`` and ``torque_mapped_tuned``,
    :class:`sar_gym.torque_control.TorqueMappedController` at the scenario's and at the tuned
    gains, and where the root is ``"pinned"`` or ``"rail"`` also ``computed_torque``,
    :class:`sar_gym.torque_control.ComputedTorqueController` at the tuned gains (those the
    search found for the mapped law: one search for both laws, so computed torque competes at
    the strongest gains found, not at the paper's 10 and 10; a free root has no computed-torque
    law, internal torques not moving the centre of mass). On Reorient (the task ``reorient``,
    every joint driven) also ``shape_cycle``: :class:`sar_gym.shape_cycle.ShapeCycleController`,
    the hand-made loop of shapes that shows the turn reachable, an open-loop reference tracked by
    a joint PD, and ``shape_cycle_feedback``, the same loop closed on the turn: scaled as it runs
    by the turn error it would end with (``feedback`` =
    :data:`sar_gym.shape_cycle.REORIENT_FEEDBACK`). They are time-varying laws, which the mapped
    laws are not.
    """
    spec = _spec(env)
    if spec.action_mode != "joint_torque":
        return AnalyticNames(*PAPER_NAMES)
    extra: tuple[str, ...] = ("computed_torque",) if spec.root in ("pinned", "rail") else ()
    if spec.task == "reorient" and len(spec.actuated_rods) == spec.n_edges - 1:
        extra += CYCLE_NAMES
    return AnalyticNames("torque_mapped", "torque_mapped_tuned", extra, joint_torque=True)


def shape_cycle_policy(env: Any, feedback: float = 0.0) -> Any:
    """Reorient's hand-made shape cycle (:class:`sar_gym.shape_cycle.ShapeCycleController` at
    its defaults) on ``env``'s motors and control period: the open loop, or with ``feedback``
    g > 0 the loop closed on the turn. It keeps a clock per row, restarted by ``episode_start``
    (:func:`agents.evaluation.episodes.run_episodes` passes it)."""
    from sar_gym.shape_cycle import ShapeCycleController

    spec = _spec(env)
    config = getattr(getattr(env, "unwrapped", env), "config", None)
    system = getattr(getattr(config, "scenario", None), "system", None)
    return ShapeCycleController(system, torque_max=float(spec.u_max), feedback=feedback,
                                dt=float(spec.dt), substeps=getattr(config, "substeps", None))


def analytic_policies(env: Any, tuned: dict[str, Any] | None,
                      safety: bool | None = None) -> dict[str, Any]:
    """The analytic policies of :func:`analytic_names` on ``env``: the law at the paper's gains
    (``baseline``; on joint torques ``torque_mapped``), given the tuned gains ``tuned`` the law
    at those (``baseline_tuned``; ``torque_mapped_tuned``) and on joint torques at a held root
    ``computed_torque`` (at the tuned gains too), and with ``safety`` ``safety_filter``
    (:func:`safety_filter_policy`; None: where ``env`` checks collisions,
    :func:`checks_collisions`)."""
    names = analytic_names(env)
    policies = {names.paper: baseline_policy(env)}
    if tuned is not None:
        policies[names.tuned] = baseline_policy(env, tuned["kc"], tuned["kv"])
        if "computed_torque" in names.extra:
            from sar_gym.torque_control import ComputedTorqueController

            policies["computed_torque"] = ComputedTorqueController(env, tuned["kc"], tuned["kv"])
    if "shape_cycle" in names.extra:
        from sar_gym.shape_cycle import REORIENT_FEEDBACK

        policies["shape_cycle"] = shape_cycle_policy(env)
        policies["shape_cycle_feedback"] = shape_cycle_policy(env, REORIENT_FEEDBACK)
    if checks_collisions(env) if safety is None else safety:
        policies["safety_filter"] = SafetyFilterPolicy()
    return policies
