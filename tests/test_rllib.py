"""RLlib training (agents/distributed/rllib.py) on a local Ray with tiny budgets: the single-agent
env runner holds sar_gym's native vector env, one iteration of each mode trains and checkpoints, the
policy adapter acts as the RLModule does on the per-rod env's own observations, and the CLI writes a
portable report that agents.evaluate reads back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.rllib")

import sar_gym  # noqa: E402
from agents.distributed import rllib  # noqa: E402
from agents.evaluation.episodes import make_eval_env  # noqa: E402
from agents.seeds import EVAL_SEED  # noqa: E402

FIVE = "sar_gym/FiveLink-v0"
# FiveLink's tuned gains (agents/evaluation/tuning.py), so no search runs
TUNED = '{"kc": 80, "kv": 20}'
TINY = {"train_batch_size": 64, "minibatch_size": 64, "num_epochs": 1,
        "num_envs_per_env_runner": 2}


@pytest.fixture(scope="module")
def local_ray():
    # address="local": a fresh instance, even where another Ray runs on this machine
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def rod_run(local_ray, tmp_path_factory):
    """``python -m agents.rllib --multi-agent`` end to end on a tiny budget (one iteration)."""
    out = tmp_path_factory.mktemp("rllib") / "rod"
    summary = rllib.main(["--env", FIVE, "--num-env-runners", "1", "--multi-agent",
                          "--seed", "3", "--total-timesteps", "100", "--out", str(out),
                          "--num-envs-per-env-runner", "2", "--episodes", "2",
                          "--val-episodes", "2", "--tuned-gains", TUNED, "--no-gifs",
                          "--hparams", '{"num_epochs": 2}'])
    return out, summary


def _module_mean(module, x: np.ndarray) -> np.ndarray:
    """The RLModule's deterministic action, read off its raw output: the Gaussian's mean (the
    first half of the distribution inputs), clipped to [-1, 1]."""
    import torch

    with torch.no_grad():
        logits = module.forward_inference({"obs": torch.as_tensor(x)})["action_dist_inputs"]
    k = logits.shape[-1] // 2
    return np.clip(logits[:, :k].numpy(), -1.0, 1.0)


@pytest.mark.slow
def test_single_agent_runs_on_the_native_vector_env(local_ray, tmp_path):
    """One iteration on the native vector env; the learner's module saved as plain data
    (module.pt, module.json) loads back equal to it, and to an RLlib checkpoint's module."""
    import torch

    hp = rllib.hyperparams(False, TINY)
    algo = rllib.build_config(FIVE, num_env_runners=1, seed=1, hp=hp).build_algo()
    try:
        held = algo.env_runner_group.foreach_env_runner(
            lambda er: (type(er.env.unwrapped).__module__, type(er.env.unwrapped).__name__,
                        er.env.unwrapped.autoreset_mode.name, er.env.unwrapped.num_envs),
            local_env_runner=False)
        assert held == [("sar_gym.envs.vector", "SARVectorEnv", "NEXT_STEP", 2)]
        result = algo.train()
        assert rllib.env_steps(result) == 64
        rllib.save_module(algo, rllib.SINGLE_MODULE_ID, tmp_path / "checkpoint")
        algo.save_to_path(tmp_path / "rllib")  # RLlib's own, as older runs saved
    finally:
        algo.stop()
    assert sorted(p.name for p in (tmp_path / "checkpoint").iterdir()) == ["module.json",
                                                                           "module.pt"]
    state = torch.load(tmp_path / "checkpoint" / "module.pt", weights_only=True)  # no code
    assert {"pi.log_std", "vf.net.mlp.0.weight"} <= set(state)  # the critic too
    module = rllib.load_module(tmp_path / "checkpoint", rllib.SINGLE_MODULE_ID)
    legacy = rllib.load_module(tmp_path / "rllib", rllib.SINGLE_MODULE_ID)
    assert not module.training and not module.inference_only
    assert module.observation_space == legacy.observation_space
    assert module.action_space == legacy.action_space
    assert state.keys() == legacy.state_dict().keys()
    for name, value in legacy.state_dict().items():
        assert torch.equal(state[name], value), name
    policy = rllib.RLlibPolicy.from_module(module, FIVE, multi_agent=False)
    obs, _ = make_eval_env(FIVE, 3).reset(seed=EVAL_SEED)
    actions, state = policy.predict(obs)
    assert state is None and actions.shape == (3, 5) and actions.dtype == np.float32
    np.testing.assert_allclose(actions, _module_mean(module, obs), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(_module_mean(module, obs), _module_mean(legacy, obs))


def test_a_saved_module_of_another_kind_is_refused(tmp_path):
    import gymnasium as gym

    box = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    with pytest.raises(FileNotFoundError, match=r"module\.json"):
        rllib.load_module(tmp_path, rllib.MODULE_ID)
    spec = {"hiddens": [8], "activation": "tanh"}
    folder = rllib.write_module(tmp_path / "m", rllib.MODULE_ID, {}, box, box, spec)
    with pytest.raises(ValueError, match="module_id must be 'other'"):
        rllib.load_module(folder, "other")
    meta = json.loads((folder / "module.json").read_text())
    (folder / "module.json").write_text(json.dumps({**meta, "module_class": "os.system"}))
    with pytest.raises(ValueError,
                       match=r"module_class must be 'agents\.distributed\.rllib\.SARPPO"):
        rllib.load_module(folder, rllib.MODULE_ID)
    with pytest.raises(ValueError, match="only Box spaces"):
        rllib.write_module(tmp_path / "d", rllib.MODULE_ID, {}, gym.spaces.Discrete(2), box, {})


def test_spaces_round_trip_through_json() -> None:
    import gymnasium as gym

    for space in (gym.spaces.Box(-np.inf, np.inf, (2, 3), np.float32),
                  gym.spaces.Box(np.array([-1.0, -50.0, -np.inf]), np.array([1.0, 50.0, 2.5e3]),
                                 (3,), np.float64)):
        d = json.loads(json.dumps(rllib._box_to_json(space), allow_nan=False))
        assert rllib._box_from_json(d) == space


def test_the_committed_run_loads_from_its_module_alone():
    """results/rllib-FiveLink-v0-rods holds the module's state and spec, no RLlib pickle, and
    acts on its task."""
    run = Path(__file__).resolve().parents[1] / "results" / "rllib-FiveLink-v0-rods"
    checkpoint = run / rllib.CHECKPOINT_DIR
    assert sorted(p.name for p in checkpoint.iterdir()) == ["module.json", "module.pt"]
    policy = rllib.RLlibPolicy.load(run)
    obs, _ = make_eval_env(FIVE, 2).reset(seed=EVAL_SEED)
    actions, _ = policy.predict(obs)
    assert actions.shape == (2, 5) and np.all(np.abs(actions) <= 1.0) and np.any(actions != 0)


@pytest.mark.slow
def test_cli_trains_the_rod_policy_and_writes_a_portable_report(rod_run):
    out, summary = rod_run
    assert {"ppo", "baseline", "baseline_tuned"} <= set(summary)
    meta = json.loads((out / "rllib.json").read_text())
    assert meta["multi_agent"] and meta["module_id"] == rllib.MODULE_ID
    assert meta["env_steps"] >= 100 and meta["iterations"] == 1  # env steps, not agent steps
    assert meta["settings"]["reward"] == "local"
    points = meta["learning_curve"]["points"]
    assert [p["timesteps"] for p in points] == [0, meta["env_steps"]]
    spec = json.loads((out / "checkpoint" / "module.json").read_text())
    assert spec["module_id"] == rllib.MODULE_ID and spec["observation_space"]["shape"] == [20]
    assert sorted(p.name for p in (out / "checkpoint").iterdir()) == ["module.json", "module.pt"]
    assert "--out DIR" in meta["command"]  # outside the repository: no path of this machine
    repo = str(Path(__file__).resolve().parents[1])
    for path in [out / "rllib.json", out / "report.json", out / "report.md",
                 *(out / "checkpoint").iterdir()]:
        data = path.read_bytes()
        for where in (str(out), str(Path.home()), repo):
            assert where.encode() not in data, (path.name, where)


@pytest.mark.slow
def test_rod_adapter_acts_as_the_module_on_the_per_rod_env(rod_run):
    """Step ``sar_gym.parallel_env`` copies beside the raw eval vector env: the adapter, given
    the vector env's observations, chooses what the module chooses from each agent's own dict
    observation."""
    out, _ = rod_run
    policy = rllib.RLlibPolicy.load(out)
    B = 2
    env = make_eval_env(FIVE, B)
    obs, _ = env.reset(seed=EVAL_SEED)
    pars = [sar_gym.parallel_env(FIVE) for _ in range(B)]
    seen = [p.reset(seed=EVAL_SEED + i)[0] for i, p in enumerate(pars)]
    for _ in range(30):
        actions, _ = policy.predict(obs)
        assert actions.shape == (B, 5)
        for i, par in enumerate(pars):
            x = np.stack([seen[i][a] for a in par.possible_agents])
            np.testing.assert_allclose(actions[i], _module_mean(policy.module, x).ravel(),
                                       rtol=0, atol=1e-6)
            seen[i] = par.step({a: actions[i, j:j + 1]
                                for j, a in enumerate(par.possible_agents)})[0]
        obs, *_ = env.step(actions)
    one, _ = policy.predict(obs[1])  # a single env's observation: one action
    # a batch of 5 rows against one of 10: torch's matmul may round the last bit differently
    np.testing.assert_allclose(one, policy.predict(obs)[0][1], rtol=0, atol=1e-6)
    # the rods really differ: the leader's row has no upstream rod, rods 4 and 5 hang from 3
    assert not np.any(seen[0]["rod_1"][10:]) and np.array_equal(seen[0]["rod_4"][10:],
                                                                seen[0]["rod_3"][:10])


@pytest.mark.slow
def test_evaluate_accepts_an_rllib_run(rod_run, tmp_path):
    from agents.evaluation import evaluate

    out, _ = rod_run
    summary = evaluate.main(["--env", FIVE, "--model", str(out), "--episodes", "2",
                             "--no-plots", "--out", str(tmp_path / "eval")])
    assert {"ppo", "baseline", "baseline_tuned"} <= set(summary)
    meta = json.loads((tmp_path / "eval" / "report.json").read_text())["meta"]
    assert meta["library"] == "rllib" and meta["tuned_gains"]["kc"] == 80  # the run's gains
    assert not Path(meta["model"]).is_absolute()


@pytest.mark.slow
def test_rod_policy_acts_on_other_trees_and_refuses_other_rows(rod_run, capsys):
    """One network per rod: it acts on a 12-link chain (rows of the same width), and a spatial
    task's wider rows are refused, by the adapter and by agents.evaluate, naming both shapes."""
    from agents.evaluation import evaluate
    from agents.training.artifacts import ModelEnvMismatch

    out, _ = rod_run
    chain = rllib.RLlibPolicy.load(out, "sar_gym/Chain-v0", {"n_links": 12})
    obs, _ = make_eval_env("sar_gym/Chain-v0", 2, {"n_links": 12}).reset(seed=EVAL_SEED)
    assert chain.predict(obs)[0].shape == (2, 12)
    with pytest.raises(ModelEnvMismatch, match=r"\(20,\).*\(36,\)"):
        rllib.RLlibPolicy.load(out, "sar_gym/FiveLink3D-v0")
    with pytest.raises(SystemExit):
        evaluate.main(["--env", "sar_gym/FiveLink3D-v0", "--model", str(out), "--episodes", "1"])
    assert "observations per rod of shape (20,)" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--num-env-runners", "-1"], "--num-env-runners must be an integer >= 0"),
    (["--total-timesteps", "0"], "--total-timesteps must be an integer >= 1"),
    (["--reward", "local"], "--reward local needs --multi-agent"),
    (["--env", "CartPole-v1"], "is not a sar_gym env id"),
    (["--hparams", '{"lr": 1e-3, "bogus": 1}'], "unknown hyperparameter(s) ['bogus']"),
    (["--env-kwargs", "[1]"], "--env-kwargs"),
    (["--tuned-gains", '{"kc": -1, "kv": 2}'], "--tuned-gains needs positive numbers"),
    (["--seed", "499999"], "training seeds must lie in"),
])
def test_bad_arguments_are_refused_with_a_clear_message(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        rllib.parse_args(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err
