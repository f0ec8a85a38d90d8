"""Walk-throughs of the documents, run as written: the commands and code they give work.

* ``docs/scenarios.md``, "New scenario": the ``capsule-cosim`` commands of the bullet,
  with ``DIR`` a temporary folder and ``<name>`` a scenario of one's own copied from a
  committed one, build its archive and run it.
* ``docs/sweeps.md``, "From Python": the code block, saved as a script with a one-cell
  spec and output folder in a temporary folder, runs a sweep on its local cluster.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_fmu_support import built_fmus

from capsule_cosim.harness.cli.main import main as cli_main
from capsule_cosim.harness.workspace import CACHE_ENV, SCENARIO_SOURCES

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _section(doc: str, start: str, end: str) -> str:
    text = (ROOT / "docs" / doc).read_text()
    return text[text.index(start) : text.index(end, text.index(start))]


def test_new_scenario_bullet_builds_and_runs_a_scenario_of_ones_own(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    bullet = _section("scenarios.md", "* **New scenario**", "* **Swap a component's FMU**")
    commands = re.findall(r"`capsule-cosim ([^`]+)`", " ".join(bullet.split()))
    assert [c.split()[0] for c in commands] == ["build", "run"], commands
    fmu_root = next(iter(built_fmus(tmp_path_factory.mktemp("docs_fmus")).values())).parent.parent
    monkeypatch.setenv(CACHE_ENV, str(fmu_root))  # the session's FMUs: nothing to rebuild
    mine = tmp_path / "mine"
    shutil.copytree(SCENARIO_SOURCES / "mpc_cam30_0to30", mine / "my_loop")
    monkeypatch.chdir(tmp_path)
    for command in commands:
        argv = shlex.split(command.replace("<name>", "my_loop").replace("DIR", "mine"))
        if argv[0] == "run":
            argv += ["--stop-time", "0.2", "--no-plot", "--out", str(tmp_path / "out")]
        assert cli_main(argv) == 0, argv
    assert (tmp_path / "out" / "results.csv").is_file()


def test_from_python_block_of_sweeps_md_runs_as_a_script(tmp_path: Path) -> None:
    block = _section("sweeps.md", "## From Python", "`run_sweep(..., client=c)`")
    code = block.split("```python\n", 1)[1].split("```", 1)[0]
    assert '"sweeps/tolerance.toml"' in code and '"sweeps-out/tolerance"' in code
    (tmp_path / "one.toml").write_text(
        'scenario = "mpc_cam30_0to30"\nstop_time = 0.2\nbackend = "inprocess"\n'
        '[[axes]]\nparameter = "controller.rate_hz"\nvalues = [10.0]\n'
    )
    script = tmp_path / "sweep_script.py"
    script.write_text(
        code.replace('"sweeps/tolerance.toml"', '"one.toml"')
        .replace('"sweeps-out/tolerance"', '"out"')
        .replace("workers=2", "workers=1")
    )
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False"}
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "out" / "results.parquet").is_file()
