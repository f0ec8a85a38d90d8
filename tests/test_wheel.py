"""Installed from a wheel into a fresh environment, the package builds and runs scenarios.

The wheel is built from a copy of this checkout's tracked files (setuptools builds in
the source folder, which must stay untouched) and installed without dependencies into a new
virtual environment that sees this environment's third-party packages through a
``.pth`` file. From an empty folder, ``capsule-cosim build``, ``run`` and ``reproduce``
must succeed, the build outputs must land in the user cache (``XDG_CACHE_HOME``), and
site-packages must gain only ``capsule_cosim`` and its dist-info.
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.long]


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 600) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


def _tracked_copy(dest: Path) -> Path:
    """Copy the checkout's tracked files (``git ls-files``) to ``dest``."""
    listed = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
    ).stdout.decode()
    for name in filter(None, listed.split("\0")):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def test_wheel_installs_one_name_and_runs_from_an_empty_folder(tmp_path: Path) -> None:
    dist = tmp_path / "dist"
    source = _tracked_copy(tmp_path / "source")
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "-w",
            str(dist),
            str(source),
        ],
        tmp_path,
        dict(os.environ),
    )
    wheel = next(dist.glob("capsule_cosim-*.whl"))
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], tmp_path, dict(os.environ))
    py = venv / "bin" / "python"
    purelib = Path(
        _run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            tmp_path,
            dict(os.environ),
        ).strip()
    )
    before = {p.name for p in purelib.iterdir()}
    (purelib / "_capsule_test_deps.pth").write_text(
        "\n".join([*site.getsitepackages(), sysconfig.get_paths()["purelib"]]) + "\n"
    )
    _run(
        [str(py), "-m", "pip", "install", "--no-deps", "--no-index", str(wheel)],
        tmp_path,
        dict(os.environ),
    )
    added = {p.name for p in purelib.iterdir()} - before - {"_capsule_test_deps.pth"}
    assert {n for n in added if not n.endswith(".dist-info")} == {"capsule_cosim"}
    assert len([n for n in added if n.endswith(".dist-info")]) == 1

    work = tmp_path / "empty"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("CAPSULE_COSIM_CACHE", "PYTHONPATH")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    exe = str(venv / "bin" / "capsule-cosim")
    _run([exe, "build"], work, env)
    cache = tmp_path / "cache" / "capsule-cosim"
    assert (cache / "fmus" / "CapsulePlant.fmu").is_file()
    assert (cache / "ssp_scenarios" / "mpc_cam30_0to30.ssp").is_file()
    out = _run(
        [exe, "run", "mpc_cam30_0to30", "--stop-time", "2", "--out", "r", "--no-plot"], work, env
    )
    assert "mpc_cam30_0to30" in out and (work / "r" / "results.csv").is_file()
    _run([exe, "reproduce", "--stop-time", "2", "--out", "rep", "--jobs", "2"], work, env)
    assert (work / "rep" / "index.html").is_file()
    assert not list(purelib.rglob("*.fmu")) and not list(purelib.rglob("*.ssp"))
