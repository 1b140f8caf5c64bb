"""`pip wheel .` gives a wheel that installs and runs in a fresh venv, with no compiler needed at
install time (issue 24). It builds the C++ extension (about a minute on two cores) and installs
the wheel's dependencies into a new venv, so it runs only when asked, as CI does (``.ci/run``
sets it): ``SAR_GYM_TEST_WHEEL=1 python -m pytest tests/test_wheel.py``."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(os.environ.get("SAR_GYM_TEST_WHEEL") != "1",
                                reason="builds a wheel; set SAR_GYM_TEST_WHEEL=1")


@pytest.mark.slow
def test_wheel_installs_and_steps_without_a_compiler(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", str(ROOT), "-w",
                    str(wheels)], check=True, capture_output=True)
    (wheel,) = wheels.glob("sar_gym-*.whl")
    env_dir = tmp_path / "venv"
    # a venv of its own: this machine's site-packages holds the editable install, whose import
    # hook would find the checkout before the wheel
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    subprocess.run([python, "-m", "pip", "install", "-q", str(wheel)], check=True,
                   capture_output=True)  # with its dependencies (numpy, gymnasium, matplotlib)
    # no compiler on the path, and away from the checkout, so only the wheel can be imported
    env = {**os.environ, "PATH": str(env_dir / "bin"), "CXX": "/nonexistent", "CC": "/nonexistent"}
    env.pop("PYTHONPATH", None)
    code = ("import gymnasium as gym, sar_gym; assert 'site-packages' in sar_gym.__file__; "
            "e = gym.make('sar_gym/FiveLink-v0'); e.reset(seed=0); "
            "print(e.step(e.action_space.sample())[1])")
    out = subprocess.run([python, "-c", code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, env=env)
    assert float(out.stdout.strip()) <= 0.0
