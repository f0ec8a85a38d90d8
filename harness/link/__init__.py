"""The link between the two PCs of the test bed (paper II-E), seen from this project.

The PC 1 end is a component (:class:`capsule_cosim.components.labview.LabviewLink`,
protocol in :mod:`capsule_cosim.components.link`). Here are the stand-ins for the other
ends, so a bridged loop runs and is tested on one machine: :mod:`.peer` plays PC 2 with
this project's MPC, :mod:`.estimator` plays PC 1 (the simulated capsule, sensors and
EKF) for a controller under test on the LabVIEW side.
"""

from capsule_cosim.harness.link.estimator import (
    estimator_overrides,
    listen_octets,
    run_estimator,
)
from capsule_cosim.harness.link.peer import (
    DEFAULT_SCENARIO,
    ControllerSession,
    PeerServer,
    SessionReport,
    connect_with_retry,
    controller_factory,
    controller_handler,
    parse_address,
)

__all__ = [
    "DEFAULT_SCENARIO",
    "ControllerSession",
    "PeerServer",
    "SessionReport",
    "connect_with_retry",
    "controller_factory",
    "controller_handler",
    "estimator_overrides",
    "listen_octets",
    "parse_address",
    "run_estimator",
]
