"""The training side: train.py, agents/ (PPO config, residual option, policies, tuning, evaluation,
report) and hyperparams/ppo.yml (also read by rl-zoo3).

One tiny ``train.py`` run per session (module-scoped fixture) provides the artifacts that most
tests below inspect; nothing here depends on the hyperparameter values in ppo.yml.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from PIL import Image
from stable_baselines3.common.vec_env import VecNormalize

import sar_gym  # noqa: F401  (registers the envs)
import train
from agents import seeds
from agents.evaluation import comparison, episodes, evaluate, report, tuning
from agents.evaluation.policies import PPOPolicy
from agents.training.ppo import DEFAULT_CONFIG, RESIDUAL_WRAPPER, load_config
from agents.training.residual import (
    Residual,
    ResidualActionWrapper,
    ResidualSettings,
    ResidualVecEnv,
    error_gate,
)
from sar_gym.baselines import DecentralizedController
from sar_gym.envs import ENV_IDS, SB3VecEnv

REPO = Path(__file__).resolve().parents[1]
ENV = "sar_gym/TwoLink-v0"
EPISODES = 4
TIMESTEPS = 1024
POLICIES = ("ppo", "baseline", "baseline_tuned")
FILES = ("model.zip", "vecnormalize.pkl", "policy.json", "report.json", "report.md",
         "learning_curve.png", "tracking.png")
GIFS = ("ppo.gif", "baseline.gif", "baseline_tuned.gif")


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """One tiny training run: (output folder, the summary train.main returned)."""
    out = tmp_path_factory.mktemp("smoke")
    summary = train.main(["--env", ENV, "--total-timesteps", str(TIMESTEPS), "--n-envs", "4",
                          "--eval-episodes", str(EPISODES), "--out", str(out),
                          "--eval-freq", "512", "--no-progress-bar", "--seed", "0"])
    return out, summary


@pytest.fixture(scope="module")
def smoke_report(smoke):
    """The smoke run's report.json, parsed."""
    return json.loads((smoke[0] / "report.json").read_text())


def _summary_only(rep: dict) -> dict:
    return {k: v for k, v in rep.items() if k != "meta"}


def _check_stats(entry: dict, where: str) -> None:
    for col in report.COLUMNS:
        assert col in entry, f"{where}: no {col}"
        s = entry[col]
        lo, mean, hi = s["ci_low"], s["mean"], s["ci_high"]
        assert all(np.isfinite([lo, mean, hi])), f"{where}.{col}: {s}"
        tol = 1e-12 * max(1.0, abs(mean))  # float rounding only
        assert lo <= mean + tol and mean <= hi + tol, f"{where}.{col}: {s}"


# -- the smoke run's artifacts -------------------------------------------------------------------


@pytest.mark.slow
def test_smoke_run_writes_every_artifact(smoke):
    """train.py writes the model, normalisation stats, metadata, reports and figures."""
    out, _ = smoke
    for name in FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "checkpoints").is_dir()
    assert any((out / "checkpoints").glob("step-*/model.zip"))  # agents/training/resume.py
    with Image.open(out / "learning_curve.png") as im:
        assert im.format == "PNG"
    with Image.open(out / "tracking.png") as im:
        assert im.format == "PNG"


@pytest.mark.slow
def test_smoke_run_gifs_are_valid(smoke):
    """With GIFs on, each policy gets an animated GIF with more than one frame."""
    out, _ = smoke
    for name in GIFS:
        path = out / name
        assert path.read_bytes()[:6] in (b"GIF87a", b"GIF89a"), name
        with Image.open(path) as im:
            assert im.format == "GIF"
            assert im.n_frames > 1, name


@pytest.mark.slow
def test_smoke_run_tensorboard_events(smoke):
    """TensorBoard event files are written under out/tb."""
    out, _ = smoke
    events = list((out / "tb").rglob("events.out.tfevents.*"))
    assert events and all(e.stat().st_size > 0 for e in events)


@pytest.mark.slow
def test_report_json_policies_and_cis(smoke, smoke_report):
    """report.json has the three policies and meta; every metric's CI brackets its mean."""
    _, summary = smoke
    assert set(smoke_report) == {*POLICIES, "meta"}
    for name in POLICIES:
        _check_stats(smoke_report[name], name)
        assert smoke_report[name]["episodes"]["mean"] == EPISODES
    assert _summary_only(smoke_report) == summary  # what main returned is what it wrote


@pytest.mark.slow
def test_report_json_meta(smoke_report):
    """meta records the training wall time and steps, the tuned gains and the learning curve."""
    meta = smoke_report["meta"]
    assert meta["env_id"] == ENV
    assert meta["episodes"] == EPISODES
    assert meta["seed"] == seeds.EVAL_SEED
    assert meta["training"]["total_timesteps"] == TIMESTEPS
    assert meta["training"]["wall_time_s"] >= 0
    assert {"kc", "kv"} <= set(meta["tuned_gains"])
    assert meta["tuned_gains"]["kc"] in tuning.KC_GRID
    assert meta["tuned_gains"]["kv"] in tuning.KV_GRID
    points = meta["learning_curve"]["points"]
    assert len(points) >= 2
    steps = [p["timesteps"] for p in points]
    assert steps[0] == 0 and steps[-1] == TIMESTEPS and steps == sorted(steps)
    assert all("rms_edge_error" in p for p in points)


@pytest.mark.slow
def test_report_md_contains_table(smoke, smoke_report):
    """report.md holds the markdown table of the summary, one row per policy."""
    text = (smoke[0] / "report.md").read_text()
    assert report.markdown_table(_summary_only(smoke_report)) in text
    for name in POLICIES:
        assert f"| {name} |" in text


@pytest.mark.slow
def test_policy_json_matches_config(smoke):
    """policy.json records the residual option of the config the run used, in the keys the
    committed results/*/policy.json files have."""
    meta = json.loads((smoke[0] / "policy.json").read_text())
    cfg = load_config(ENV)
    assert meta["env_id"] == ENV
    assert {"residual_scale", "residual_gains", "residual_gate", "tuned_gains", "config",
            "seed"} <= set(meta)
    assert ResidualSettings.from_meta(meta) == cfg.residual
    assert cfg.residual is None and meta["residual_scale"] is None  # plain PPO by default
    assert meta["variant"] == "ppo" and meta["train_env_kwargs"] == {}


@pytest.mark.slow
def test_report_json_has_no_absolute_paths(smoke, smoke_report):
    """No path of this machine in report.json: the config is stored relative to the repo."""
    strings = list(_strings(smoke_report))
    assert strings
    for text in strings:
        assert not os.path.isabs(text), text
        assert str(REPO) not in text and str(smoke[0]) not in text, text
    assert smoke_report["meta"]["training"]["config"] == "hyperparams/ppo.yml"


def _strings(tree):
    if isinstance(tree, str):
        yield tree
    elif isinstance(tree, dict):
        for v in tree.values():
            yield from _strings(v)
    elif isinstance(tree, list):
        for v in tree:
            yield from _strings(v)


@pytest.mark.slow
def test_ppo_policy_acts_on_raw_obs_like_training_stack(smoke):
    """PPOPolicy.load normalises raw obs with the saved stats and adds the residual's baseline."""
    out, _ = smoke
    cfg = load_config(ENV)
    probe = episodes.make_eval_env(ENV, 1)
    policy = PPOPolicy.load(out / "model.zip", ENV, device="cpu")
    raw = _obs_batch(n=5, seed=123)
    vn = VecNormalize.load(str(out / "vecnormalize.pkl"), SB3VecEnv(ENV, num_envs=5))
    vn.training = False
    normed = vn.normalize_obs(raw) if vn.norm_obs else raw
    a, _ = policy.model.predict(normed, deterministic=True)
    if cfg.residual is not None:
        a = Residual(probe, cfg.residual).action(raw, a)
    got, _ = policy.predict(raw)
    np.testing.assert_allclose(got, a, rtol=0, atol=1e-6)
    one, _ = policy.predict(raw[0])
    np.testing.assert_allclose(one, a[0], rtol=0, atol=1e-6)


# -- evaluation ----------------------------------------------------------------------------------


def test_baseline_evaluation_is_deterministic():
    """The baseline on the same seeds gives identical metrics twice, and others on other seeds."""
    probe = episodes.make_eval_env(ENV, 1)
    pol = {"baseline": DecentralizedController(probe)}
    a, runs_a = comparison.compare(ENV, pol, EPISODES, seeds.EVAL_SEED)
    b, runs_b = comparison.compare(ENV, pol, EPISODES, seeds.EVAL_SEED)
    c, _ = comparison.compare(ENV, pol, EPISODES, seeds.EVAL_SEED + 1000)
    assert a == b
    for k, v in runs_a["baseline"].metrics.items():
        np.testing.assert_array_equal(v, runs_b["baseline"].metrics[k])
    assert a["baseline"]["return"]["mean"] != c["baseline"]["return"]["mean"]
    assert a["baseline"]["rms_edge_error"]["mean"] != c["baseline"]["rms_edge_error"]["mean"]


@pytest.mark.slow
def test_evaluate_cli_reproduces_training_report(smoke, smoke_report, tmp_path):
    """`python -m agents.evaluate --model model.zip` reproduces the smoke run's report numbers."""
    out, _ = smoke
    summary = evaluate.main(["--env", ENV, "--model", str(out / "model.zip"),
                             "--episodes", str(EPISODES), "--seed", str(seeds.EVAL_SEED),
                             "--out", str(tmp_path), "--no-plots"])
    rep = json.loads((tmp_path / "report.json").read_text())
    assert set(rep) == {*POLICIES, "meta"}
    assert _summary_only(rep) == summary
    assert summary == _summary_only(smoke_report)
    assert rep["meta"]["tuned_gains"] == smoke_report["meta"]["tuned_gains"]
    assert (tmp_path / "report.md").is_file()
    assert not (tmp_path / "tracking.png").exists()  # --no-plots


def test_evaluate_cli_baseline_only(tmp_path):
    """`--policy baseline` needs no model and reports the baseline alone."""
    summary = evaluate.main(["--env", ENV, "--policy", "baseline", "--episodes", str(EPISODES),
                             "--out", str(tmp_path), "--no-plots"])
    rep = json.loads((tmp_path / "report.json").read_text())
    assert set(summary) == {"baseline"}
    assert set(rep) == {"baseline", "meta"}
    _check_stats(rep["baseline"], "baseline")


def test_evaluate_cli_ppo_without_model_errors(tmp_path):
    """`--policy ppo` without --model is a usage error."""
    with pytest.raises(SystemExit) as e:
        evaluate.main(["--env", ENV, "--policy", "ppo", "--episodes", "2", "--out",
                       str(tmp_path), "--no-plots"])
    assert e.value.code != 0
    assert not (tmp_path / "report.json").exists()


# -- agents.evaluation.report ----------------------------------------------------------------------


def test_bootstrap_ci_brackets_mean_and_is_seeded():
    """bootstrap_ci brackets the sample mean and is reproducible."""
    v = np.random.default_rng(3).normal(2.0, 1.0, 40)
    lo, hi = report.bootstrap_ci(v)
    assert lo < v.mean() < hi
    assert report.bootstrap_ci(v) == (lo, hi)
    assert report.bootstrap_ci(v, seed=1) != (lo, hi)
    assert report.bootstrap_ci(np.full(5, 7.0)) == (7.0, 7.0)


def test_worst_half_mean():
    """worst_half_mean is the mean of the larger half."""
    assert report.worst_half_mean([1, 2, 3, 4]) == 3.5
    assert report.worst_half_mean([4, 1, 3, 2]) == 3.5
    assert report.worst_half_mean([5.0]) == 5.0


def test_summarize_adds_worst_half_rms():
    """summarize gives mean and CI per metric and adds worst_half_rms."""
    rng = np.random.default_rng(0)
    metrics = {m: rng.uniform(0.0, 1.0, 8) for m in episodes.METRICS}
    s = report.summarize(metrics)
    assert set(report.COLUMNS) <= set(s)
    _check_stats(s, "summary")
    assert s["worst_half_rms"]["mean"] == report.worst_half_mean(metrics["rms_edge_error"])
    assert s["worst_half_rms"]["mean"] >= s["rms_edge_error"]["mean"]
    assert s["return"]["mean"] == pytest.approx(metrics["return"].mean())


def test_markdown_table_row_per_policy():
    """markdown_table has a header, a rule and one row per policy."""
    rng = np.random.default_rng(1)
    summary = {name: report.summarize({m: rng.uniform(0.0, 1.0, 6) for m in episodes.METRICS})
               for name in POLICIES}
    lines = report.markdown_table(summary).splitlines()
    assert len(lines) == 2 + len(POLICIES)
    assert all(c in lines[0] for c in report.COLUMNS)
    for name, line in zip(POLICIES, lines[2:], strict=True):
        assert line.startswith(f"| {name} |")
        assert line.count("|") == len(report.COLUMNS) + 2


# -- agents.training.ppo.load_config ---------------------------------------------------------------


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_load_config_every_registered_id(env_id):
    """hyperparams/ppo.yml has a usable entry for every registered id."""
    with open(DEFAULT_CONFIG) as f:
        raw = yaml.safe_load(f)[env_id]
    cfg = load_config(env_id)
    assert cfg.env_id == env_id
    assert cfg.n_envs >= 1 and cfg.n_timesteps >= 1
    assert cfg.n_envs == int(raw.get("n_envs", cfg.n_envs))
    assert cfg.n_timesteps == int(float(raw["n_timesteps"]))
    for key in ("n_envs", "n_timesteps", "policy", "normalize", "env_wrapper"):
        assert key not in cfg.ppo_kwargs
    if "policy_kwargs" in raw:
        assert isinstance(cfg.ppo_kwargs["policy_kwargs"], dict)
    if isinstance(raw.get("normalize"), str):
        assert cfg.normalize == ast.literal_eval(raw["normalize"])
    if "env_wrapper" in raw:
        assert isinstance(cfg.residual, ResidualSettings)


def test_load_config_unknown_id_raises():
    """An id without an entry is a ValueError."""
    with pytest.raises(ValueError, match="no entry"):
        load_config("sar_gym/NoSuchEnv-v0")


def test_load_config_parses_custom_file(tmp_path):
    """normalize, policy_kwargs and the residual wrapper's scale, kc, kv and gate are parsed."""
    path = tmp_path / "ppo.yml"
    path.write_text(
        f"{ENV}:\n"
        "  n_envs: 3\n"
        "  n_timesteps: !!float 2e3\n"
        "  policy: 'MlpPolicy'\n"
        "  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
        "  env_wrapper:\n"
        f"    - {RESIDUAL_WRAPPER}:\n"
        "        scale: 0.25\n"
        "        kc: 20\n"
        "        kv: 5\n"
        "        gate: 0.1\n"
        "  n_steps: 64\n"
        "  policy_kwargs: \"dict(log_std_init=-1.0, net_arch=dict(pi=[32], vf=[32]))\"\n"
        "sar_gym/FiveLink-v0:\n"
        "  n_timesteps: 1000\n"
        f"  env_wrapper: {RESIDUAL_WRAPPER}\n"
        "sar_gym/Chain-v0:\n"
        "  n_timesteps: 1000\n")
    cfg = load_config(ENV, path)
    assert (cfg.n_envs, cfg.n_timesteps, cfg.policy) == (3, 2000, "MlpPolicy")
    assert cfg.normalize == {"norm_obs": True, "norm_reward": False}
    assert cfg.residual == ResidualSettings(scale=0.25, kc=20.0, kv=5.0, gate=0.1)
    assert cfg.ppo_kwargs == {"n_steps": 64, "policy_kwargs": {
        "log_std_init": -1.0, "net_arch": {"pi": [32], "vf": [32]}}}
    five = load_config("sar_gym/FiveLink-v0", path)  # the wrapper named without kwargs
    assert five.residual == ResidualSettings(scale=0.5)
    chain = load_config("sar_gym/Chain-v0", path)
    assert chain.normalize is None and chain.residual is None


def test_load_config_normalize_true_means_defaults(tmp_path):
    """`normalize: true` (rl-zoo3: VecNormalize with its defaults) turns normalisation on."""
    path = tmp_path / "ppo.yml"
    path.write_text(f"{ENV}:\n  n_timesteps: 1000\n  normalize: true\n")
    assert load_config(ENV, path).normalize == {}


def test_load_config_rejects_other_wrappers(tmp_path):
    """train.py knows only the residual env_wrapper."""
    path = tmp_path / "ppo.yml"
    path.write_text(f"{ENV}:\n  env_wrapper: gymnasium.wrappers.ClipAction\n")
    with pytest.raises(ValueError, match="env_wrapper"):
        load_config(ENV, path)


# -- the residual option ---------------------------------------------------------------------------


def _obs_batch(env_id: str = ENV, n: int = 6, seed: int = 0) -> np.ndarray:
    env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    obs, _ = env.reset(seed=seed)
    env.close()
    return obs


@pytest.mark.parametrize("gate", [None, 0.1])
def test_residual_action_zero_correction_is_baseline(gate):
    """With a zero correction the residual action is the baseline's, batched and single."""
    env = gym.make(ENV)
    res = Residual(env, ResidualSettings(scale=0.5, gate=gate))
    obs = _obs_batch()
    zero = np.zeros((obs.shape[0], *env.action_space.shape), dtype=np.float32)
    expected, _ = DecentralizedController(env).predict(obs)
    np.testing.assert_array_equal(res.action(obs, zero), expected)
    np.testing.assert_array_equal(res.action(obs[0], zero[0]), expected[0])
    full = res.action(obs, np.ones_like(zero))
    assert np.all(np.abs(full) <= 1.0) and not np.array_equal(full, expected)


@pytest.mark.parametrize("gate", [None, 0.1])
def test_residual_wrapper_zero_actions_reproduce_baseline(gate):
    """ResidualActionWrapper with zero actions follows the DecentralizedController trajectory."""
    wrapped = ResidualActionWrapper(gym.make(ENV), scale=0.5, gate=gate)
    plain = gym.make(ENV)
    ctrl = DecentralizedController(plain)
    ow, _ = wrapped.reset(seed=7)
    op, _ = plain.reset(seed=7)
    zero = np.zeros(wrapped.action_space.shape, dtype=np.float32)
    steps = 0
    while True:
        np.testing.assert_array_equal(ow, op)
        ow, rw, tw, uw, _ = wrapped.step(zero)
        op, rp, tp, up, _ = plain.step(ctrl.predict(op)[0])
        steps += 1
        assert (rw, tw, uw) == (rp, tp, up)
        if tp or up:
            break
    np.testing.assert_array_equal(ow, op)
    assert steps == 500 and up and not tp


def test_error_gate_zero_on_target_one_far():
    """error_gate is ~0 with r = r_d and rdot = rdot_d, and ~1 far from the target."""
    layout = gym.make(ENV).unwrapped.sar_spec.obs
    on = _on_target(_obs_batch(), layout)
    w_on = error_gate(on, layout, 0.1)
    assert w_on.shape == (len(on), layout.n_edges)
    np.testing.assert_allclose(w_on, 0.0, atol=1e-6)
    far = on.copy()
    layout.field(far, "desired_direction")[...] = -layout.field(far, "direction")  # opposite
    w_far = error_gate(far, layout, 0.1)
    np.testing.assert_allclose(w_far, 1.0, atol=1e-6)
    w_one = error_gate(far[0], layout, 0.1)  # a single observation
    np.testing.assert_allclose(w_one, w_far[:1])


def _on_target(obs: np.ndarray, layout) -> np.ndarray:
    """``obs`` with every rod exactly on its desired direction and rate."""
    on = np.array(obs, copy=True)
    layout.field(on, "desired_direction")[...] = layout.field(on, "direction")
    layout.field(on, "desired_rate")[...] = layout.field(on, "rate")
    return on


def test_gate_fades_the_correction_on_target():
    """With a gate, a correction on target changes nothing; far from it, it acts in full."""
    env = gym.make(ENV)
    base = DecentralizedController(env)
    layout = env.unwrapped.sar_spec.obs
    obs = _on_target(_obs_batch(), layout)
    layout.field(obs, "desired_acceleration")[...] = 0.0
    c = np.full((len(obs), layout.n_edges), 0.3, dtype=np.float32)
    gated = Residual(env, ResidualSettings(scale=0.5, gate=0.1)).action(obs, c)
    np.testing.assert_allclose(gated, base.predict(obs)[0], atol=1e-6)
    ungated = Residual(env, ResidualSettings(scale=0.5)).action(obs, c)
    np.testing.assert_allclose(ungated, np.clip(base.predict(obs)[0] + 0.15, -1, 1), atol=1e-6)


@pytest.mark.parametrize("gate", [None, 0.1])
@pytest.mark.parametrize("corrections", ["zero", "random"])
def test_residual_vec_env_matches_single_wrappers(corrections, gate):
    """ResidualVecEnv over SB3VecEnv equals ResidualActionWrapper over single envs seeded s + i."""
    n, seed, steps = 3, 11, 50
    venv = ResidualVecEnv(SB3VecEnv(ENV, num_envs=n, seed=seed),
                          ResidualSettings(scale=0.5, gate=gate))
    singles = [ResidualActionWrapper(gym.make(ENV), scale=0.5, gate=gate) for _ in range(n)]
    vobs = venv.reset()
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    rng = np.random.default_rng(5)
    shape = (n, *venv.action_space.shape)
    for _ in range(steps):
        np.testing.assert_allclose(vobs, sobs, rtol=0, atol=1e-6)
        a = (rng.uniform(-1, 1, shape) if corrections == "random" else np.zeros(shape))
        a = a.astype(np.float32)
        vobs, vrew, vdone, _ = venv.step(a)
        res = [e.step(a[i]) for i, e in enumerate(singles)]
        sobs = np.stack([r[0] for r in res])
        np.testing.assert_allclose(vrew, [r[1] for r in res], rtol=1e-5, atol=1e-6)
        assert not vdone.any() and not any(r[2] or r[3] for r in res)
    np.testing.assert_allclose(vobs, sobs, rtol=0, atol=1e-6)


# -- tuning ----------------------------------------------------------------------------------------


@pytest.mark.slow
def test_tune_gains_picks_the_grid_best_and_is_deterministic(smoke_report):
    """tune_gains returns the grid's best (kc, kv), the same as the smoke run's tuning."""
    res = tuning.tune_gains(ENV)
    grid = res["grid"]
    scores = np.asarray(grid["mean_return"])
    assert scores.shape == (len(grid["kc"]), len(grid["kv"]))
    assert grid["kc"] == list(tuning.KC_GRID) and grid["kv"] == list(tuning.KV_GRID)
    a, b = np.unravel_index(np.argmax(scores), scores.shape)
    assert (res["kc"], res["kv"]) == (grid["kc"][a], grid["kv"][b])
    assert res["mean_return"] == scores.max()
    assert res["mean_return"] >= scores[grid["kc"].index(10.0), grid["kv"].index(10.0)]
    assert res == smoke_report["meta"]["tuned_gains"]  # train.py ran the same search


# -- rl-zoo3 and train.py's defaults ---------------------------------------------------------------


@pytest.mark.slow
def test_rl_zoo3_trains_from_hyperparams(tmp_path):
    """rl-zoo3's own trainer reads hyperparams/ppo.yml and saves."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", ENV,
           "--gym-packages", "sar_gym", "-conf", "hyperparams/ppo.yml", "-n", "2048",
           "-f", str(tmp_path), "--eval-freq", "-1", "--seed", "0"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    models = list((tmp_path / "ppo").rglob("*.zip"))
    assert models, f"no model under {tmp_path / 'ppo'}"
    assert any((tmp_path / "ppo").rglob("vecnormalize.pkl"))


def test_train_parse_args_defaults():
    """parse_args([]) trains TwoLink-v0 from hyperparams/ppo.yml."""
    args = train.parse_args([])
    assert args.env == ENV
    assert Path(args.config).resolve() == (REPO / "hyperparams" / "ppo.yml").resolve()
    assert args.total_timesteps is None and args.n_envs is None and args.out is None
    assert args.gifs
    cfg = load_config(args.env, args.config)
    assert cfg.env_id == ENV and cfg.n_timesteps > 0
