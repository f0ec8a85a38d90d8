"""The bridged scenario end to end over loopback: equal to the all-local run; faults stop it.

Both scenarios are generated from the code into the test's folder, so the comparison
does not depend on whether the committed sources are current.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv
from test_link_support import (
    GARBAGE,
    SHORT_COMMAND,
    FakePeer,
    close_after,
    echo,
    free_port,
    hello_with,
)

from capsule_cosim.harness import workspace
from capsule_cosim.harness.fmu.build import build_fmus
from capsule_cosim.harness.link import (
    ControllerSession,
    PeerServer,
    SessionReport,
    connect_with_retry,
    controller_factory,
    controller_handler,
)
from capsule_cosim.harness.run.assemble import RunResult, run_loaded
from capsule_cosim.harness.run.overrides import apply_overrides
from capsule_cosim.harness.run.session import record_run
from capsule_cosim.harness.scenarios.catalogue import (
    LABVIEW_NAME,
    labview_scenario,
    paper_scenario,
)
from capsule_cosim.harness.ssp import load_scenario, pack, write_sources

pytestmark = pytest.mark.slow
LOCAL = "mpc_ekf_cam1_0to30"
CLI = [sys.executable, "-m", "capsule_cosim.harness.cli.main"]


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sources")
    write_sources(paper_scenario(LOCAL), root / LOCAL)
    write_sources(labview_scenario(), root / LABVIEW_NAME)
    return root


@pytest.fixture(scope="module")
def local_20s(sources: Path) -> RunResult:
    return run_loaded(load_scenario(sources / LOCAL, backend="inprocess"), "inprocess")


def bridged(sources: Path, dest: Path, *overrides: str) -> Path:
    """The LabVIEW scenario's sources with ``overrides`` written to ``dest``."""
    loaded = load_scenario(sources / LABVIEW_NAME, backend="inprocess")
    write_sources(apply_overrides(loaded, list(overrides)).scenario, dest)
    return dest


class Pc2:
    """The stand-in PC 2 with the local scenario's MPC, serving one link in a thread."""

    def __init__(self, sources: Path, delay_s: float = 0.0) -> None:
        factory, _ = controller_factory(str(sources / LOCAL))
        self.server = PeerServer("127.0.0.1", 0, controller_handler(factory, delay_s))
        self.port = self.server.address[1]
        self.reports: list[SessionReport] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.reports.extend(self.server.serve(sessions=1))

    def join(self) -> list[SessionReport]:
        """Wait for the link to end; the session reports."""
        self.thread.join(20.0)
        self.server.stop()
        return self.reports


def max_diff_deg(a: np.ndarray, b: np.ndarray) -> float:
    assert a.shape == b.shape
    return float(np.max(np.abs(np.degrees(a - b))))


def test_lockstep_inprocess_equals_the_local_run(
    sources: Path, local_20s: RunResult, tmp_path: Path
) -> None:
    pc2 = Pc2(sources)
    folder = bridged(sources, tmp_path / "b", f"link.port={pc2.port}")
    result = run_loaded(load_scenario(folder, backend="inprocess"), "inprocess")
    assert result.error is None and result.sim_s == 20.0
    assert max_diff_deg(result.data["plant.theta"], local_20s.data["plant.theta"]) <= 1e-9
    for k in range(1, 5):
        assert np.array_equal(result.data[f"link.u{k}"], local_20s.data[f"controller.u{k}"])
    assert np.max(local_20s.data["controller.u1"]) > 0.3  # the MPC did act
    age = result.data["link.age"]
    assert age[0] == -1.0  # no command at the start
    assert np.allclose(age[1:], 0.1, rtol=0, atol=1e-12)  # each command one period old
    del result
    [report] = pc2.join()
    assert report.answered == 200


def test_lockstep_fmu_equals_the_local_run(
    sources: Path, local_20s: RunResult, tmp_path: Path
) -> None:
    pc2 = Pc2(sources)
    fmus = build_fmus(workspace.fmu_dir())
    folder = bridged(sources, tmp_path / "b", f"link.port={pc2.port}")
    archive = pack(folder, tmp_path / "b.ssp", fmus["LabviewLink"].parent)
    result = run_loaded(load_scenario(archive, backend="fmu"), "fmu")
    assert result.error is None and result.sim_s == 20.0
    assert max_diff_deg(result.data["plant.theta"], local_20s.data["plant.theta"]) <= 1e-9
    [report] = pc2.join()
    assert (report.answered, report.ended) == (200, "bye")  # fmi2Terminate said bye


def test_answer_delay_slows_lockstep_but_changes_nothing(sources: Path, tmp_path: Path) -> None:
    pc2 = Pc2(sources, delay_s=0.05)
    folder = bridged(sources, tmp_path / "b", f"link.port={pc2.port}")
    stop = Fraction(3, 2)
    result = run_loaded(load_scenario(folder, backend="inprocess"), "inprocess", stop)
    local = run_loaded(load_scenario(sources / LOCAL, backend="inprocess"), "inprocess", stop)
    assert result.error is None
    assert result.wall_s >= 15 * 0.05  # 15 exchanges, each answered 50 ms late
    assert max_diff_deg(result.data["plant.theta"], local.data["plant.theta"]) <= 1e-9


def test_cli_peer_and_run(sources: Path, tmp_path: Path) -> None:
    """``capsule-cosim peer --role controller`` and ``capsule-cosim run`` as two processes."""
    proc = subprocess.Popen(
        [
            *CLI,
            "peer",
            "--role",
            "controller",
            "--listen",
            "127.0.0.1:0",
            "--sessions",
            "1",
            "--scenario",
            str(sources / LOCAL),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = proc.stdout.readline() if proc.stdout else ""
        assert "listening on 127.0.0.1:" in first, proc.stderr.read() if proc.stderr else ""
        port = int(first.rsplit(":", 1)[1])
        folder = bridged(sources, tmp_path / "b", f"link.port={port}")
        run = subprocess.run(
            [
                *CLI,
                "run",
                str(folder),
                "--backend",
                "inprocess",
                "--stop-time",
                "4",
                "--out",
                str(tmp_path / "out"),
                "--no-plot",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert run.returncode == 0, run.stderr
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0 and "40 commands sent" in out
    res = read_csv(str(tmp_path / "out" / "results.csv"))
    local = record_run(sources / LOCAL, "inprocess", tmp_path / "local", Fraction(4), plot=False)
    assert max_diff_deg(res["plant.theta"], local.result.data["plant.theta"]) <= 1e-9
    # Counted from PC 2's control start (1 s) and target, as the all-local run counts.
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    for key in ("control_start_s", "target_deg", "settling_time_s", "overshoot_deg", "iae_deg_s"):
        assert metrics[key] == local.metrics[key], key
    assert metrics["control_start_s"] == 1.0


def test_cli_estimator_role_serves_a_controller(sources: Path, tmp_path: Path) -> None:
    """``peer --role estimator`` (PC 1 listening) with this project's MPC connecting as PC 2."""
    port = free_port()
    proc = subprocess.Popen(
        [
            *CLI,
            "peer",
            "--role",
            "estimator",
            "--listen",
            f"127.0.0.1:{port}",
            "--stop-time",
            "3",
            "--out",
            str(tmp_path / "pc1"),
            "--timeout",
            "30",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        factory, _ = controller_factory(str(sources / LOCAL))
        report = ControllerSession(
            connect_with_retry("127.0.0.1", port, 30.0), factory, initiator=True
        ).run()
        _out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert report.answered == 30
    res = read_csv(str(tmp_path / "pc1" / "results.csv"))
    local = record_run(sources / LOCAL, "inprocess", tmp_path / "local", Fraction(3), plot=False)
    assert max_diff_deg(res["plant.theta"], local.result.data["plant.theta"]) <= 1e-9
    metrics = json.loads((tmp_path / "pc1" / "metrics.json").read_text())
    assert (metrics["control_start_s"], metrics["iae_deg_s"]) == (1.0, local.metrics["iae_deg_s"])


FAULTS = {
    "peer closes mid-run": (close_after(12), "inprocess", "closed the connection"),
    "garbage answer": (echo(12, after=GARBAGE), "inprocess", "garbage from the peer"),
    "wrong field count": (echo(12, after=SHORT_COMMAND), "inprocess", "wrong field count"),
    "peer stalls": (echo(12), "inprocess", "within timeout_s = 0.5 s"),
    "stall, fmu": (echo(12), "fmu", "within timeout_s = 0.5 s"),
    "not listening": (None, "fmu", "connection refused"),
    "wrong version": (hello_with(version=7), "fmu", "speaks protocol version 7"),
    "wrong hello fields": (hello_with(command_fields=("t", "u1")), "fmu", "expects command fields"),
}
SET_UP_FAULTS = ("not listening", "wrong version", "wrong hello fields")


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_cli_fault_gives_one_line_nonzero_exit_and_keeps_what_ran(
    fault: str, sources: Path, tmp_path: Path
) -> None:
    script, backend, needle = FAULTS[fault]
    peer = FakePeer(script) if script is not None else None
    try:
        port = peer.port if peer is not None else free_port()
        folder = bridged(sources, tmp_path / "b", f"link.port={port}", "link.timeout_s=0.5")
        target = folder
        if backend == "fmu":
            fmu_dir = build_fmus(workspace.fmu_dir())["LabviewLink"].parent
            target = pack(folder, tmp_path / "b.ssp", fmu_dir)
        out = tmp_path / "out"
        run = subprocess.run(
            [
                *CLI,
                "run",
                str(target),
                "--backend",
                backend,
                "--stop-time",
                "3",
                "--out",
                str(out),
                "--no-plot",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        if peer is not None:
            peer.close()
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert needle in lines[0] and f"127.0.0.1:{port}" in lines[0] and "component link" in lines[0]
    if fault in SET_UP_FAULTS:  # the run does not start: nothing to keep
        assert run.returncode == 2 and "component link failed during set-up" in lines[0]
        assert not (out / "results.csv").exists()
        return
    assert run.returncode == 1
    rows = read_csv(str(out / "results.csv"))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] is False and needle in metrics["error"]
    assert rows["time"][-1] >= 1.2  # twelve exchanges answered, then the fault
    assert rows["time"][-1] < 3.0
    assert all(math.isfinite(x) for x in rows["plant.theta"])


def test_unreachable_peer_inprocess_fails_at_set_up(sources: Path, tmp_path: Path) -> None:
    port = free_port()
    folder = bridged(sources, tmp_path / "b", f"link.port={port}", "link.timeout_s=0.5")
    with pytest.raises(
        RuntimeError, match=f"component link failed during set-up: .*127.0.0.1:{port}"
    ):
        run_loaded(load_scenario(folder, backend="inprocess"), "inprocess")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--role", "controller", "--listen", "nowhere"], "--listen 'nowhere': expected HOST:PORT"),
        (
            ["--role", "controller", "--listen", "127.0.0.1:0", "--delay-ms", "-5"],
            "finite delay >= 0",
        ),
        (["--role", "estimator", "--listen", "127.0.0.1:0"], "needs a fixed port"),
        (["--role", "controller", "--listen", "127.0.0.1:0", "--scenario", "x/none.ssp"], "x/none"),
    ],
)
def test_cli_peer_bad_arguments_give_one_line(args: list[str], needle: str) -> None:
    run = subprocess.run([*CLI, "peer", *args], capture_output=True, text=True, timeout=60)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1, run.stderr
    assert lines[0].startswith("capsule-cosim peer: error: ") and needle in lines[0]
    assert "listening" not in run.stdout  # refused before it claims to listen


def test_cli_peer_estimator_on_a_port_in_use_says_so_before_it_claims_to_listen() -> None:
    import socket

    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        args = ["peer", "--role", "estimator", "--listen", f"127.0.0.1:{port}", "--timeout", "5"]
        run = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=60)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1, run.stderr
    assert f"--listen 127.0.0.1:{port}: cannot listen there: Address already in use" in lines[0]
    assert "listening" not in run.stdout + run.stderr


def test_cli_peer_estimator_names_its_scenario_when_no_controller_connects(
    tmp_path: Path,
) -> None:
    import socket

    with socket.create_server(("127.0.0.1", 0)) as probe:
        port = probe.getsockname()[1]
    args = ["--role", "estimator", "--listen", f"127.0.0.1:{port}", "--timeout", "1"]
    run = subprocess.run(
        [*CLI, "peer", *args, "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1, run.stderr
    assert lines[0].startswith(
        "capsule-cosim peer: error: scenario labview_mpc_ekf_cam1_0to30: component link "
        "failed during set-up: no peer connected"
    ), lines[0]
