"""Long waits show progress (issue 24, item 4): phase lines and bars on stderr, stdout unchanged,
quiet by default outside the CLIs and with ``--quiet``; off a terminal, a line at most every
``LOG_INTERVAL_S`` and at least about that often while a wait goes on (agents/progress.py)."""

from __future__ import annotations

import re
import time

import pytest

import train
from agents import progress as pg
from agents.evaluation import tuning

ENV = "sar_gym/TwoLink-v0"


@pytest.fixture
def fast_log(monkeypatch):
    """Off-terminal bars (capsys's stderr is no TTY) that print at every redraw chance."""
    monkeypatch.setattr(pg, "LOG_INTERVAL_S", 0.0)


def test_progress_is_off_in_tests_and_nests():
    assert not pg.cli_process() and not pg.enabled()  # pytest's __main__ is no CLI of ours
    with pg.shown():
        assert pg.enabled() and not pg.enabled(False)
        with pg.shown(False):
            assert not pg.enabled() and pg.enabled(True)
        assert pg.enabled()
    assert not pg.enabled()


@pytest.mark.slow
def test_tune_gains_prints_its_phase_and_progress_to_stderr_only(capsys, fast_log, monkeypatch):
    monkeypatch.setattr(tuning, "KC_GRID", (40.0, 160.0, 640.0))  # 6 pairs, not 48: fast
    monkeypatch.setattr(tuning, "KV_GRID", (10.0, 40.0))
    quiet = tuning.tune_gains(ENV, episodes=2)
    assert capsys.readouterr() == ("", "")  # the default outside a CLI: silent
    shown = tuning.tune_gains(ENV, episodes=2, progress=True)
    out, err = capsys.readouterr()
    assert shown == quiet and out == ""
    lines = err.splitlines()
    assert lines[0] == f"tuning gains: 6 (k_c, k_v) pairs x 2 episodes on {ENV}"
    assert all("\r" not in line for line in lines)  # whole lines in a log, no redraws
    assert re.search(r"^tuning gains: 100%.*6/6 ", lines[-1]), err
    assert any(re.search(r" [1-5]/6 ", line) for line in lines[1:-1]), err


@pytest.mark.slow
def test_a_log_gets_a_line_per_interval_while_nothing_moves(monkeypatch, capsys):
    """The heartbeat: a bar that does not move still writes a line about every interval (not
    one per redraw chance), and a phase shorter than the interval writes none."""
    monkeypatch.setattr(pg, "LOG_INTERVAL_S", 0.3)
    pg.phase("waiting: 2 jobs", progress=True)
    with pg.bar(2, "waiting", unit="job", progress=True) as bar:
        time.sleep(1.65)  # one job that takes 5.5 intervals
        bar.update()
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "waiting: 2 jobs"
    beats = [line for line in err if "0/2" in line]
    assert 3 <= len(beats) <= 6, err  # ~ at 0.3, 0.6, ..., 1.5 s
    assert "2/2" not in err[-1] and "1/2" in err[-1]  # closed at 1 of 2: the last line says so
    with pg.bar(3, "short", progress=True) as bar:
        bar.update(3)
    assert capsys.readouterr().err == ""


def _train_argv(out, *extra):
    return ["--env", ENV, "--total-timesteps", "256", "--n-envs", "4", "--eval-freq", "128",
            "--eval-episodes", "2", "--no-gifs", "--no-progress-bar", "--tuned-gains",
            '{"kc": 160, "kv": 40}', "--seed", "0", "--out", str(out), *extra]


def _stdout_of(text: str, out) -> str:
    """stdout with what differs between two runs made the same: the folder, the seconds."""
    return re.sub(r"trained in \d+ s", "trained in N s", text.replace(str(out), "OUT"))


@pytest.mark.slow
def test_train_shows_its_stages_on_stderr_and_stdout_is_the_same(tmp_path, capsys, fast_log):
    train.main(_train_argv(tmp_path / "quiet", "--quiet"))
    quiet_out, quiet_err = capsys.readouterr()
    with pg.shown():  # as when run as `python train.py`
        train.main(_train_argv(tmp_path / "shown"))
    out, err = capsys.readouterr()
    assert _stdout_of(out, tmp_path / "shown") == _stdout_of(quiet_out, tmp_path / "quiet")
    for says in ("training: 256 steps on 4 envs", "training: 100%", "256/256",
                 f"held-out evaluation: 3 policies x 2 episodes on {ENV}",
                 "evaluating: 100%", "3/3", "writing the report: report.json, report.md"):
        assert says in err, err
        assert says not in quiet_err


@pytest.mark.parametrize("module", ["train", "agents.evaluate", "agents.study", "agents.transfer",
                                    "agents.rllib"])
def test_every_cli_takes_quiet(module):
    import importlib

    parse = importlib.import_module(module).parse_args
    argv = ["--quiet"] if module != "agents.study" else ["--quiet", "--variants", "ppo"]
    parsed = parse(argv)
    args = parsed[1] if isinstance(parsed, tuple) else parsed
    assert args.quiet is True


def test_evaluate_quiet_silences_its_progress(tmp_path, capsys, fast_log):
    from agents.evaluation import evaluate

    argv = ["--env", ENV, "--policy", "baseline", "--episodes", "1", "--no-plots"]
    with pg.shown():  # as if run from the command line
        evaluate.main([*argv, "--out", str(tmp_path / "loud")])
        loud = capsys.readouterr()
        evaluate.main([*argv, "--out", str(tmp_path / "quiet"), "--quiet"])
        quiet = capsys.readouterr()
    assert "held-out evaluation" in loud.err and quiet.err == ""
    assert loud.out.replace("loud", "quiet") == quiet.out
