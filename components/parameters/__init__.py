"""Every parameter of the capsule components, with its unit and source.

One module per part of the loop: :mod:`.plant` (the capsule and the current drivers),
:mod:`.sensing` (the IMU, the camera and the estimators) and :mod:`.control` (the
schedule, the MPC and the on-off baseline); the parameter mixins they share live with
their topic (``faults``, ``filters``, ``geometry``, ``governor``).

Sources are marked *paper* (with the section), *derived* (how), *datasheet* (part
named by the paper), *literature*, *design* (the rule, in ``docs/calibration.md``) or
*assumed*. The paper does not give damping, alpha, tau_c, du_max, noise levels or the
gyro bias; ``docs/calibration.md`` says where each of those values comes from.

All values are SI: m, kg, s, rad, A, V, ohm, H.
"""

from .control import (
    SETTLING_BAND_DEG,
    THETA_REF,
    ModelKnowledge,
    MpcParams,
    OnOffParams,
    ScheduleParams,
)
from .plant import DIAGONAL, PATTERNS, VERTICAL, DriverParams, G, PlantParams
from .sensing import CameraOnlyParams, CameraParams, EkfParams, ImuParams

__all__ = [
    "DIAGONAL",
    "PATTERNS",
    "SETTLING_BAND_DEG",
    "THETA_REF",
    "VERTICAL",
    "CameraOnlyParams",
    "CameraParams",
    "DriverParams",
    "EkfParams",
    "G",
    "ImuParams",
    "ModelKnowledge",
    "MpcParams",
    "OnOffParams",
    "PlantParams",
    "ScheduleParams",
]
