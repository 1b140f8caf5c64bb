"""Committed results hold no absolute path of any machine, in text or binary files (issue 21,
item 5).

Every file under ``results/`` that git tracks or would add (tracked, plus untracked files that
``.gitignore`` does not exclude; every file when git is unavailable) is read as bytes, and so are
the members of each zip archive (SB3's ``model.zip``, torch's ``module.pt``) and the
base64-encoded cloudpickles SB3 keeps in a ``model.zip``'s ``data`` JSON. A path is absolute if
it starts at a POSIX root folder such as ``/work/``, ``/root/``, ``/home/``, ``/tmp/``,
``/Users/`` (not preceded by a name character, so ``results/x/data/`` is not one), a Windows
drive and two folders (``C:\\Users\\bob\\``, ``D:/runs/x/``) or ``file://``.
train.py and agents.rllib write none since issue 21 (a one-off script rewrote the older files).
"""

from __future__ import annotations

import base64
import json
import re
import subprocess
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "results"

POSIX = re.compile(rb"(?<![A-Za-z0-9_.~-])/(?:work|root|home|tmp|Users|mnt|opt|usr|var|private"
                   rb"|scratch|srv)/[A-Za-z0-9_.-]")
# a drive and two folders of name characters: one folder (``O:/06Z/``) is met by chance in the
# bytes of a model's float weights
WINDOWS = re.compile(rb"(?<![A-Za-z0-9])[A-Za-z]:(?:\\\\|\\|/)"
                     rb"(?:[A-Za-z0-9_. -]{2,}(?:\\\\|\\|/)){2}")
URI = re.compile(rb"file://")
PATTERNS = (POSIX, WINDOWS, URI)


def absolute_paths(data: bytes) -> list[str]:
    """Each absolute path in ``data``, cut at a quote or after 60 bytes."""
    return [data[m.start():m.start() + 60].split(b'"')[0].decode("utf-8", "replace")
            for pat in PATTERNS for m in pat.finditer(data)]


def paths_in(data: bytes, name: str = "") -> list[str]:
    """Absolute paths in a file's bytes, its zip members (decompressed) and, in an SB3
    ``data`` member, its serialized (base64) objects."""
    found = absolute_paths(data)
    if data[:4] != b"PK\x03\x04":
        return found
    import io

    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile:
        return found
    with archive:
        for info in archive.infolist():
            member = archive.read(info)
            found += [f"{info.filename}: {p}" for p in paths_in(member, info.filename)]
            if info.filename == "data":
                try:
                    blob = json.loads(member)
                except ValueError:
                    continue
                for key, value in blob.items() if isinstance(blob, dict) else ():
                    if isinstance(value, dict) and isinstance(value.get(":serialized:"), str):
                        raw = base64.b64decode(value[":serialized:"])
                        found += [f"data[{key}]: {p}" for p in absolute_paths(raw)]
    return found


def results_files() -> list[Path]:
    """The files under results/ that are or would be committed."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "results"],
            cwd=REPO, capture_output=True, check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return sorted(p for p in RESULTS.rglob("*") if p.is_file())
    files = {REPO / name.decode() for name in listed.split(b"\0") if name}
    return sorted(p for p in files if p.is_file())  # a tracked file deleted here is not read


@pytest.mark.slow
def test_results_hold_no_absolute_path() -> None:
    files = results_files()
    assert len(files) > 100  # the committed results are there to be read
    offenders = {}
    for path in files:
        found = paths_in(path.read_bytes())
        if found:
            offenders[path.relative_to(REPO).as_posix()] = sorted(set(found))[:2]
    assert not offenders, (
        f"{len(offenders)} file(s) under results/ hold an absolute path (the tool that made "
        f"them must be given a relative path, or none): {json.dumps(offenders, indent=1)}")


@pytest.mark.parametrize("data", [
    b'{"tensorboard_log": "/work/main/results/x/tb"}', b"\x80\x04/root/.cache/x",
    b"see /home/alice/runs", b"/tmp/pytest-of-root/x", b'"C:\\\\Users\\\\bob\\\\x"',
    b"D:/runs/fivelink/model.zip", b"file:///srv/x", b"/Users/bob/sar"])
def test_the_patterns_find_absolute_paths(data: bytes) -> None:
    assert paths_in(data)


@pytest.mark.parametrize("data", [
    b"results/study-TwoLink-v0/trials/ppo-s0/tb", b"module/data/0", b"checkpoint/module.pt",
    b"../tmp/x is relative", b"a ratio 3:1/2", b"DIR/model.zip", b"~/runs"])
def test_the_patterns_pass_relative_paths(data: bytes) -> None:
    assert not paths_in(data)


def test_a_path_inside_a_compressed_zip_member_is_found(tmp_path: Path) -> None:
    """A deflated member hides its text from a plain grep; the test reads it decompressed, and
    reads SB3's base64 cloudpickles."""
    path = tmp_path / "model.zip"
    serialized = base64.b64encode(b"\x80\x05cloudpickle /home/u/agents/training/ppo.py").decode()
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("log.txt", "saved to /tmp/run/tb\n" * 20)
        z.writestr("data", json.dumps({"lr_schedule": {":serialized:": serialized}}))
    data = path.read_bytes()
    assert b"/tmp/run" not in data  # compressed
    found = paths_in(data)
    assert any(f.startswith("log.txt: /tmp/run") for f in found)
    assert any(f.startswith("data[lr_schedule]: /home/u") for f in found)


@pytest.mark.slow
def test_a_new_training_run_writes_no_absolute_path(tmp_path: Path) -> None:
    """train.py into a folder outside the repository (an absolute --out under /tmp): its
    model.zip and every file it leaves, TensorBoard's events included, name no absolute path
    of the run's folder."""
    import train

    out = tmp_path / "run"
    train.main(["--env", "sar_gym/TwoLink-v0", "--total-timesteps", "64", "--n-envs", "2",
                "--eval-freq", "64", "--out", str(out), "--quiet", "--no-gifs",
                "--eval-episodes", "1", "--tuned-gains", '{"kc": 8, "kv": 4}'])
    with zipfile.ZipFile(out / "model.zip") as z:
        assert json.loads(z.read("data"))["tensorboard_log"] is None
    assert list((out / "tb").rglob("events.out.tfevents.*"))  # TensorBoard still logs there
    written = [p for p in out.rglob("*") if p.is_file()]
    assert {"model.zip", "report.json", "policy.json"} <= {p.name for p in written}
    offenders = {p.name: paths_in(p.read_bytes()) for p in written if paths_in(p.read_bytes())}
    assert not offenders, offenders
