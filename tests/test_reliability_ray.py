"""Issue 23, item 10: ``agents.study --backend ray --address A`` with no Ray cluster at A fails
in seconds with one line naming A and how to start a head (``ray start --head``), where
``ray.init`` alone retried for more than 300 s without a word. The address is probed first
(``agents.distributed.tune_backend.check_address``): one that accepts a connection passes, one that
does not is refused after ``CONNECT_S``."""

from __future__ import annotations

import importlib.util
import socket
import subprocess
import sys
import time

import pytest

from agents.training.artifacts import REPO

pytestmark = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                                reason="Ray is the [distributed] extra")


def _free_port() -> int:
    """A port nothing listens on (the OS's pick, closed again)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_address_is_probed_before_ray_init():
    from agents.distributed.tune_backend import ClusterUnreachable, check_address

    port = _free_port()
    t0 = time.monotonic()
    with pytest.raises(ClusterUnreachable, match=f"--address 127.0.0.1:{port}.*ray start --head"):
        check_address(f"127.0.0.1:{port}", timeout=1.0)
    assert time.monotonic() - t0 < 5
    with socket.create_server(("0.0.0.0", 0)) as server:  # as a head's GCS would listen
        check_address(f"127.0.0.1:{server.getsockname()[1]}", timeout=1.0)  # answers: passes
    check_address("local")  # a local Ray: nothing to probe
    with pytest.raises(ValueError, match="--address nonsense"):
        check_address("nonsense")


@pytest.mark.slow
def test_study_on_an_address_with_no_cluster_fails_fast_naming_it(tmp_path):
    address = f"127.0.0.1:{_free_port()}"
    out = tmp_path / "s"
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "agents.study", "--env", "sar_gym/TwoLink-v0", "--seeds", "1",
         "--variants", "ppo", "--total-timesteps", "1024", "--episodes", "2", "--conditions",
         "nominal", "--backend", "ray", "--address", address, "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=40)
    assert time.monotonic() - t0 < 40
    assert proc.returncode != 0
    err = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert address in err[-1] and "ray start --head" in err[-1], proc.stderr[-2000:]
    assert not out.exists()  # refused before anything ran
