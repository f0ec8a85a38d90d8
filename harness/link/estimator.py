"""The stand-in for PC 1: the simulated capsule serving estimates to a controller under test.

For a controller on the LabVIEW side (or any program speaking the protocol of
:mod:`capsule_cosim.components.link`) this runs the bridged scenario in process with
its link listening: plant, drivers, IMU, camera and EKF are simulated, each estimate is
sent to the controller that connected, and its commands drive the coils. The run is
recorded like ``capsule-cosim run`` (``results.csv``, ``metrics.json``,
``trajectory.png``).
"""

from __future__ import annotations

import ipaddress
import socket
import tempfile
from fractions import Fraction
from pathlib import Path

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.run.overrides import apply_overrides
from capsule_cosim.harness.run.session import RecordedRun, record_run
from capsule_cosim.harness.scenarios.catalogue import LABVIEW_NAME
from capsule_cosim.harness.ssp import load_scenario, write_sources
from capsule_cosim.harness.workspace import SCENARIO_SOURCES


def listen_octets(host: str, port: int) -> bytes:
    """The four octets of the IPv4 address PC 1 listens on, ``host:port`` checked.

    Raises
    ------
    UserError
        ``host`` is not an IPv4 address or name, or ``port`` is 0 (the controller
        under test must know where to connect).
    """
    if port == 0:
        raise UserError("--listen: PC 1 needs a fixed port (not 0) for the controller to connect")
    try:
        octets = ipaddress.IPv4Address(socket.gethostbyname(host)).packed
    except (OSError, ValueError):
        raise UserError(f"--listen: {host!r} is not an IPv4 address or a known host name") from None
    # The address must be free to listen on before PC 1 says it listens (the link binds
    # it again at set-up; SO_REUSEADDR, as the link's socket, ignores a closed one).
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise UserError(
                f"--listen {host}:{port}: cannot listen there: {exc.strerror or exc}"
            ) from None
    return octets


def estimator_overrides(host: str, port: int, timeout_s: float) -> list[str]:
    """The ``link.*`` overrides that make the link listen on ``host:port``.

    Raises
    ------
    UserError
        As :func:`listen_octets`.
    """
    octets = listen_octets(host, port)
    return [
        *(f"link.host{k + 1}={octet}" for k, octet in enumerate(octets)),
        f"link.port={port}",
        "link.listen=1",
        f"link.timeout_s={timeout_s!r}",
    ]


def run_estimator(
    host: str,
    port: int,
    out: Path,
    timeout_s: float = 60.0,
    stop_time: Fraction | None = None,
    scenario: Path | None = None,
) -> RecordedRun:
    """Listen on ``host:port`` for one controller and run the bridged loop with it.

    Parameters
    ----------
    host, port : str, int
        Where PC 1 listens.
    out : Path
        Output folder of the recorded run.
    timeout_s : float
        How long to wait for the controller to connect, and for each command, s.
    stop_time : Fraction, optional
        Stop time, s (default: the scenario's).
    scenario : Path, optional
        Source folder of a scenario with a component ``link`` (default: the LabVIEW
        scenario's sources).

    Returns
    -------
    RecordedRun
        What was recorded (its ``result.error`` says why a run stopped early).
    """
    source = scenario or SCENARIO_SOURCES / LABVIEW_NAME
    loaded = load_scenario(source, backend="inprocess")
    try:
        apply_overrides(loaded, estimator_overrides(host, port, timeout_s))
        with tempfile.TemporaryDirectory(prefix="capsule-cosim-pc1-") as tmp:
            folder = Path(tmp) / loaded.scenario.name
            write_sources(loaded.scenario, folder)
            try:
                return record_run(folder, "inprocess", out, stop_time)
            except UserError as exc:  # named by the scenario, not the passing folder
                name = loaded.scenario.name
                text = str(exc).replace(f"file {folder}", f"scenario {name}")
                raise UserError(text.replace(str(folder), name)) from None
    finally:
        loaded.cleanup()
