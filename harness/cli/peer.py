"""``capsule-cosim peer``: stand in for one PC of the test bed over the TCP/IP link.

``--role controller`` plays PC 2: it runs this project's MPC (the ``controller`` of
``--scenario``) on the estimates it receives and answers with commands, either
listening (``--listen HOST:PORT``, port 0 picks a free one) or connecting to a PC 1
that listens (``--connect HOST:PORT``). ``--role estimator`` plays PC 1: it listens,
and runs the bridged scenario with the controller that connects, recording the run
into ``--out``. The first line printed is the address listened on.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from capsule_cosim.components.link import LinkError
from capsule_cosim.harness.cli.paths import path_arg, scenario_arg
from capsule_cosim.harness.link import (
    DEFAULT_SCENARIO,
    ControllerSession,
    PeerServer,
    connect_with_retry,
    controller_factory,
    controller_handler,
    listen_octets,
    parse_address,
    run_estimator,
)
from capsule_cosim.harness.master import TimeError, UserError, to_fraction
from capsule_cosim.harness.scenarios.catalogue import LABVIEW_NAME
from capsule_cosim.harness.workspace import prepare_out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``capsule-cosim peer``."""
    parser.add_argument("--role", choices=("controller", "estimator"), required=True)
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--listen", metavar="HOST:PORT", help="listen for the other PC here")
    where.add_argument(
        "--connect", metavar="HOST:PORT", help="controller role: connect to a listening PC 1"
    )
    parser.add_argument(
        "--delay-ms", type=float, default=0.0, help="controller role: hold each answer D ms"
    )
    parser.add_argument(
        "--scenario",
        type=scenario_arg,
        default=None,
        help=f"controller role: scenario whose controller runs (default {DEFAULT_SCENARIO})",
    )
    parser.add_argument(
        "--sessions", type=int, default=None, help="controller role: serve N links, then exit"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=60.0,
        help="longest wait for the other PC to connect, s, and then for each of its messages "
        "(the estimator's commands, the controller's estimates); a listening controller waits "
        "this long for each link (default %(default)g; inf: no limit)",
    )
    parser.add_argument("--stop-time", default=None, help="estimator role: stop time, s")
    parser.add_argument(
        "--out",
        type=path_arg,
        default=None,
        help=f"estimator role: output folder (default results/{LABVIEW_NAME})",
    )


def _say(line: str) -> None:
    print(line, flush=True)


def main(args: argparse.Namespace) -> int:
    """Serve as the chosen PC; exit 0 when done, 1 if a run stopped early or a link
    (of ``--connect``, or one of the ``--sessions`` served) was refused or broken."""
    if not (math.isfinite(args.delay_ms) and args.delay_ms >= 0):
        raise UserError(f"--delay-ms {args.delay_ms}: must be a finite delay >= 0")
    if math.isnan(args.timeout) or args.timeout <= 0:
        raise UserError(f"--timeout {args.timeout}: must be a wait > 0 s (inf: no limit)")
    if args.sessions is not None and args.sessions < 1:
        raise UserError(f"--sessions {args.sessions}: must be at least 1")
    if args.role == "estimator":
        return _estimator(args)
    for option, value in (("--out", args.out), ("--stop-time", args.stop_time)):
        if value is not None:
            raise UserError(
                f"{option} applies to --role estimator (the controller records nothing)"
            )
    if args.connect:
        host, port = parse_address(args.connect, "--connect")
    else:
        host, port = parse_address(args.listen, "--listen")
    scenario = args.scenario or DEFAULT_SCENARIO
    factory, model = controller_factory(scenario)
    delay = args.delay_ms / 1000.0
    wait = args.timeout if math.isfinite(args.timeout) else None
    what = f"capsule-cosim peer: controller ({model} of {scenario})"
    if args.connect:
        conn = connect_with_retry(host, port, args.timeout)
        _say(f"{what} connected to {host}:{port}")
        report = ControllerSession(conn, factory, delay, initiator=True, timeout_s=wait).run()
        if report.failed:
            raise LinkError(str(report))
        _say(str(report))
        return 0
    server = PeerServer(host, port, controller_handler(factory, delay, wait))
    _say(f"{what} listening on {server.address[0]}:{server.address[1]}")
    reports = server.serve(args.sessions, log=_say, wait_s=wait)
    return 1 if any(report.failed for report in reports) else 0  # each was logged


def _estimator(args: argparse.Namespace) -> int:
    if args.connect:
        raise UserError("--role estimator listens: give --listen HOST:PORT")
    if args.delay_ms:
        raise UserError("--delay-ms applies to --role controller")
    if args.sessions is not None:
        raise UserError("--sessions applies to --role controller")
    if args.scenario is not None:
        raise UserError(
            f"--scenario applies to --role controller (the estimator runs {LABVIEW_NAME})"
        )
    if not math.isfinite(args.timeout):
        raise UserError(f"--timeout {args.timeout}: the estimator waits a finite time, s")
    host, port = parse_address(args.listen, "--listen")
    stop = None
    if args.stop_time is not None:
        try:
            stop = to_fraction(args.stop_time)
        except TimeError as exc:
            raise UserError(f"--stop-time {args.stop_time}: {exc}") from None
        if stop <= 0:
            raise UserError(f"--stop-time {args.stop_time}: must be after the start (0 s)")
    listen_octets(host, port)  # a bad address stops here, before saying it listens
    out = Path(args.out) if args.out else Path("results") / LABVIEW_NAME
    prepare_out(out)  # an unusable --out stops here, before listening
    _say(f"capsule-cosim peer: estimator (simulated PC 1) listening on {host}:{port}")
    run = run_estimator(host, port, out, args.timeout, stop)
    if run.result.error is not None:
        print(
            f"capsule-cosim peer: error: {run.result.error} (results up to "
            f"t = {run.result.sim_s:.3f} s written to {run.out})",
            file=sys.stderr,
        )
        return 1
    _say(f"{run.name}: {run.result.simulated_s:.1f} s simulated; results in {run.out}")
    return 0
