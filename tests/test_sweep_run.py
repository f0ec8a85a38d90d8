"""Sweeps on a Dask LocalCluster of two worker processes: results, resume, failures, CLI."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import dask
import pytest
from distributed.client import FutureCancelledError
from distributed.scheduler import KilledWorker

from capsule_cosim.components.closed_loop import paper_config
from capsule_cosim.harness import workspace
from capsule_cosim.harness.master import SlaveError
from capsule_cosim.harness.scenarios.catalogue import scenario_from_config
from capsule_cosim.harness.ssp import pack, write_sources
from capsule_cosim.harness.sweep import dask_client, load_spec, read_results, run_sweep
from capsule_cosim.harness.sweep.cells import Cell
from capsule_cosim.harness.sweep.runner import failed_row, stuck_steps
from capsule_cosim.harness.sweep.worker import end_worker, stuck_step_reporter

NAME = "mpc_ekf_cam1_0to30"
STOP = "2.0"
CLI = [sys.executable, "-m", "capsule_cosim.harness.cli.main", "sweep"]


@pytest.fixture(scope="module")
def client() -> Iterator[Any]:
    with dask_client(workers=2, dashboard_address=":0") as c:
        yield c


def quiet(_: str) -> None:
    """Discard the sweep's log lines."""


def write_spec(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def direct_metrics(tmp: Path, row: dict[str, Any]) -> dict[str, Any]:
    """``capsule-cosim run`` of the paper scenario with a row's values, built independently."""
    cfg = paper_config("mpc_ekf_cam1", "0to30")
    cfg = dataclasses.replace(
        cfg,
        controller=dataclasses.replace(cfg.controller, rate_hz=row["controller.rate_hz"]),
        camera=dataclasses.replace(
            cfg.camera, hold_rate_hz=row["camera.hold_rate_hz"], seed=row["camera.seed"]
        ),
        imu=dataclasses.replace(cfg.imu, seed=row["imu.seed"]),
    )
    src = tmp / f"src-{row['cell']}"
    write_sources(scenario_from_config(NAME, cfg, "direct run"), src)
    archive = pack(src, tmp / f"{row['cell']}.ssp", workspace.fmu_dir())
    out = tmp / f"run-{row['cell']}"
    cmd = [*CLI[:-1], "run", str(archive), "--stop-time", STOP, "--out", str(out), "--no-plot"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.slow
@pytest.mark.long
def test_a_2x2x2_sweep_on_two_workers_matches_direct_runs(tmp_path: Path, client: Any) -> None:
    spec = load_spec(
        write_spec(
            tmp_path / "grid.toml",
            f"""
scenario = "{NAME}"
stop_time = {STOP}
metrics = ["settling_time_s", "settled", "overshoot_deg", "iae_deg_s", "peak_current_a",
           "estimate_rms_deg", "final_theta_deg"]
[[axes]]
parameter = "controller.rate_hz"
values = [8.0, 10.0]
[[axes]]
parameter = "camera.hold_rate_hz"
values = [5.0, 30.0]
[seeds]
values = [[1, 2], [3, 7]]
""",
        )
    )
    outcome = run_sweep(spec, tmp_path / "out", client=client, log=quiet)
    assert (outcome.cells, outcome.ran, outcome.skipped, outcome.failed) == (8, 8, 0, 0)
    assert outcome.workers == 2 and outcome.dashboard is not None
    rows = read_results(tmp_path / "out").to_pylist()
    assert [r["status"] for r in rows] == ["ok"] * 8
    assert len({r["worker"] for r in rows}) == 2  # both processes ran cells
    assert (
        len({(r["controller.rate_hz"], r["camera.hold_rate_hz"], r["imu.seed"]) for r in rows}) == 8
    )
    first, last = rows[1], rows[6]
    assert first["estimate_rms_deg"] != last["estimate_rms_deg"]
    for row in (first, last):
        direct = direct_metrics(tmp_path, row)
        assert {m: direct[m] for m in spec.metrics} == {m: row[m] for m in spec.metrics}
    csv = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(csv) == 9 and csv[0].startswith('"cell","scenario","seed"')


ALPHA_SPEC = """
scenario = "mpc_cam30_0to30"
backend = "inprocess"
stop_time = 2.0
metrics = ["settling_time_s", "iae_deg_s", "peak_current_a"]
[[axes]]
parameter = "plant.alpha"
values = {values}
"""


@pytest.mark.slow
def test_a_rerun_skips_the_finished_cells(tmp_path: Path, client: Any) -> None:
    path, out = tmp_path / "alpha.toml", tmp_path / "out"
    spec = load_spec(write_spec(path, ALPHA_SPEC.format(values="[1.0, 0.9]")))
    first = run_sweep(spec, out, client=client, log=quiet)
    assert (first.ran, first.skipped) == (2, 0)
    before = read_results(out).to_pylist()
    spec = load_spec(write_spec(path, ALPHA_SPEC.format(values="[1.0, 0.9, 0.95]")))
    second = run_sweep(spec, out, client=client, log=quiet)
    assert (second.cells, second.ran, second.skipped) == (3, 1, 2)
    after = read_results(out).to_pylist()
    assert after[:2] == before  # the same rows, timings and workers: not run again
    assert after[2]["plant.alpha"] == 0.95 and after[2]["status"] == "ok"
    third = run_sweep(spec, out, client=client, log=quiet)
    assert (third.ran, third.skipped, third.workers) == (0, 3, 0)
    assert read_results(out).to_pylist() == after


@pytest.mark.slow
def test_a_failing_cell_is_recorded_and_the_sweep_goes_on(tmp_path: Path, client: Any) -> None:
    spec = load_spec(
        write_spec(tmp_path / "bad.toml", ALPHA_SPEC.format(values="[1.0, -0.5, 0.9]"))
    )
    outcome = run_sweep(spec, tmp_path / "out", client=client, log=quiet)
    assert (outcome.ran, outcome.failed) == (3, 1)
    ok, bad, also_ok = read_results(tmp_path / "out").to_pylist()
    assert bad["status"] == "failed" and "alpha" in bad["error"]
    assert bad["iae_deg_s"] is None and bad["plant.alpha"] == -0.5
    assert [ok["status"], also_ok["status"]] == ["ok", "ok"]
    assert ok["iae_deg_s"] > 0 and also_ok["iae_deg_s"] > 0  # measured: 1 s off target
    retried = run_sweep(spec, tmp_path / "out", client=client, retry_failed=True, log=quiet)
    assert (retried.ran, retried.skipped, retried.failed) == (1, 2, 1)


@pytest.mark.slow
@pytest.mark.long
def test_the_command_line_runs_resumes_and_draws(tmp_path: Path) -> None:
    path = write_spec(
        tmp_path / "cli.toml",
        ALPHA_SPEC.format(values="[1.0, -0.5]")
        + '[[axes]]\nparameter = "camera.hold_rate_hz"\nvalues = [5.0, 30.0]\n',
    )
    cmd = [*CLI, str(path), "--out", str(tmp_path / "out"), "--workers", "2"]
    cmd += ["--dashboard-address", ":0"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr  # a cell failed
    assert "4 cells (4 run, 0 already done, 2 failed)" in proc.stdout
    assert "Dask dashboard: http://" in proc.stderr
    for name in ("results.parquet", "results.csv", "heatmap_settling_time.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert "4 cells (0 run, 4 already done, 2 failed)" in again.stdout, again.stderr


def test_a_bad_spec_is_one_line_and_exit_2(tmp_path: Path) -> None:
    path = write_spec(tmp_path / "bad.toml", 'scenario = "mpc_cam30_0to30"\nstop_time = "soon"\n')
    proc = subprocess.run(
        [*CLI, str(path), "--out", str(tmp_path / "out")], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"capsule-cosim sweep: error: file {path}: stop_time: 'soon' is not a number"
    )


class LosingClient:
    """A client whose scatter fails ``losses`` times as a worker lost mid-broadcast does."""

    def __init__(self, losses: int) -> None:
        self.losses = losses
        self.scatters = 0
        self.waits = 0

    def scatter(self, payload: Any, broadcast: bool, hash: bool) -> str:
        self.scatters += 1
        if self.scatters <= self.losses:
            raise KeyError("tcp://127.0.0.1:46435")
        return f"future of {payload}"

    def wait_for_workers(self, n: int) -> None:
        self.waits += 1


def test_a_worker_lost_while_the_scenario_is_broadcast_is_tried_again() -> None:
    from capsule_cosim.harness.sweep.runner import SCATTER_TRIES, _broadcast

    c = LosingClient(SCATTER_TRIES - 1)
    assert _broadcast(c, NAME, "payload") == "future of payload"
    assert (c.scatters, c.waits) == (SCATTER_TRIES, SCATTER_TRIES - 1)


def test_a_cluster_that_keeps_losing_workers_is_one_line() -> None:
    from capsule_cosim.harness.master import UserError
    from capsule_cosim.harness.sweep.runner import SCATTER_TRIES, _broadcast

    with pytest.raises(UserError) as err:
        _broadcast(LosingClient(SCATTER_TRIES), NAME, "payload")
    assert str(err.value) == (
        f"sweep: the cluster lost a worker while receiving scenario {NAME} "
        f"({SCATTER_TRIES} attempts): KeyError: 'tcp://127.0.0.1:46435'"
    )


@pytest.mark.slow
def test_a_worker_ended_by_a_stuck_step_names_the_hang_in_the_cells_row() -> None:
    """A step stuck where the watchdog cannot interrupt it ends its worker
    (:func:`end_worker`); the hang it publishes first becomes the cell's error. (One
    worker, and no rescheduling of a task whose worker died, to keep it short.)"""
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        dask_client(workers=1, dashboard_address=":0") as client,
    ):
        check_stuck_step_row(client)


def check_stuck_step_row(client: Any) -> None:
    hang = SlaveError("imu", 0.5, "its step did not return within 30 s of wall time")

    def stuck_cell() -> None:
        # as run_cell and the watchdog do: the reporter made in the task's thread, the
        # worker ended from another thread
        publish = stuck_step_reporter()
        watchdog = threading.Thread(target=end_worker, args=(publish, hang))
        watchdog.start()
        watchdog.join()

    task = "cell-stuck-step"
    fut = client.submit(stuck_cell, key=task, pure=False)
    with pytest.raises((KilledWorker, FutureCancelledError)) as lost:
        fut.result()
    published = stuck_steps(client)
    assert published == {task: str(hang)}
    cell = Cell(key="c0", scenario=NAME, mode="override", labels=(), values=())
    row = failed_row(cell, lost.value, published.get(task))
    assert row["status"] == "failed"
    assert row["error"] == (
        "component imu failed at t = 0.500000 s: its step did not return within 30 s of "
        f"wall time; the worker running it was ended ({type(lost.value).__name__})"
    )
    assert stuck_step_reporter() is None  # outside a task: nothing to publish to
