"""Plant physics against closed forms and a tight-tolerance reference integration."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from capsule_cosim.components.dynamics import PitchModel, actuated_jacobian, pitch_rhs
from capsule_cosim.components.parameters import DIAGONAL, G, PlantParams
from capsule_cosim.components.plant import Plant

THETA_30 = math.radians(30.0)


@pytest.fixture(scope="module")
def model() -> PitchModel:
    return PitchModel.from_params(PlantParams())


def diag(i: float) -> tuple[float, float, float, float]:
    return (DIAGONAL[0] * i, DIAGONAL[1] * i, DIAGONAL[2] * i, DIAGONAL[3] * i)


def run_plant(
    plant: Plant, currents: tuple[float, ...], t_end: float, h: float = 1e-3
) -> np.ndarray:
    for k, name in enumerate(("i1", "i2", "i3", "i4")):
        plant.u[name] = currents[k]
    n = round(t_end / h)
    out = np.empty((n + 1, 2))
    out[0] = plant.theta, plant.omega
    for k in range(n):
        plant.do_step(k * h, h)
        out[k + 1] = plant.theta, plant.omega
    return out


def test_static_equilibrium_current_balances_gravity(model: PitchModel) -> None:
    p = PlantParams()
    i0 = model.equilibrium_current(THETA_30)
    tau_fe = p.alpha * (
        model.torque_map.tau_per_amp(THETA_30)[0] + model.torque_map.tau_per_amp(THETA_30)[2]
    )
    assert i0 == pytest.approx(p.m * G * p.L * math.cos(THETA_30) / tau_fe, rel=1e-12)
    assert 0.0 < i0 <= 1.0
    plant = Plant(PlantParams(theta0=THETA_30))
    traj = run_plant(plant, diag(i0), 2.0)
    assert np.max(np.abs(traj[:, 0] - THETA_30)) < 1e-9


def test_small_signal_frequency_matches_linearisation(model: PitchModel) -> None:
    i0 = model.equilibrium_current(THETA_30)
    A, _ = actuated_jacobian(np.array([THETA_30, 0.0, i0]), model)
    a21, a22 = A[1, 0], A[1, 1]
    assert a21 < 0, "the 30 deg equilibrium must be restoring"
    wd = math.sqrt(-a21 - (a22 / 2) ** 2)  # damped frequency of theta'' = a21 d + a22 d'
    plant = Plant(PlantParams(theta0=THETA_30 + math.radians(0.2)))
    traj = run_plant(plant, diag(i0), 3.0, h=1e-4)
    x = traj[:, 0] - THETA_30
    crossings = np.nonzero(np.diff(np.sign(x)) != 0)[0]
    t_cross = crossings * 1e-4
    period = 2 * np.mean(np.diff(t_cross))
    assert 2 * math.pi / period == pytest.approx(wd, rel=2e-3)
    # decay rate of the envelope equals -a22/2 = c_theta / (2 I_p)
    peaks = [np.max(np.abs(x[a:b])) for a, b in itertools.pairwise(crossings)]
    rate = -np.polyfit(t_cross[1:], np.log(peaks), 1)[0]
    assert rate == pytest.approx(-a22 / 2, rel=0.05)


def test_integration_matches_solve_ivp_over_10_s(model: PitchModel) -> None:
    """A 10 s oscillation from 20 deg about the 30 deg equilibrium (no stop contact)."""
    i0 = model.equilibrium_current(THETA_30)
    cur = diag(i0)
    theta0 = math.radians(20.0)
    plant = Plant(PlantParams(theta0=theta0), model=model)
    traj = run_plant(plant, cur, 10.0)
    ref = solve_ivp(
        lambda t, x: pitch_rhs(t, (x[0], x[1]), cur, model),
        (0.0, 10.0),
        [theta0, 0.0],
        method="DOP853",
        rtol=1e-11,
        atol=1e-12,
        t_eval=np.linspace(0.0, 10.0, 10001),
    )
    assert ref.success
    assert np.min(ref.y[0]) > 0.0 and np.max(ref.y[0]) < math.pi / 2
    err_deg = np.degrees(np.max(np.abs(traj[:, 0] - ref.y[0])))
    assert err_deg < 0.01
    # the error PlantParams.substep_s states as its source is this one
    source = next(f for f in dataclasses.fields(PlantParams) if f.name == "substep_s")
    stated = re.match(r"derived: ([0-9.e-]+) deg max error", str(source.metadata["source"]))
    assert stated is not None
    assert float(stated.group(1)) / 1.5 < err_deg < float(stated.group(1)) * 1.5


def test_rests_on_the_surface_until_the_current_lifts_it(model: PitchModel) -> None:
    plant = Plant(PlantParams(theta0=0.0), model=model)
    lift = model.mgL / model.pattern_tau(0.0)
    traj = run_plant(plant, diag(0.95 * lift), 0.5)
    assert np.all(traj == 0.0)
    traj = run_plant(plant, diag(1.05 * lift), 0.5)
    assert traj[-1, 0] > math.radians(1.0)


@pytest.mark.parametrize(("theta0", "stops"), [(1.25, (0.0, 1.0)), (0.25, (0.5, 1.5))])
def test_start_beyond_a_stop_is_refused(theta0: float, stops: tuple[float, float]) -> None:
    # No state of the capsule lies beyond a stop: the start is refused, not moved onto it.
    with pytest.raises(ValueError, match=rf"theta0 = {theta0} rad is outside the stops"):
        PlantParams(theta0=theta0, theta_min=stops[0], theta_max=stops[1])


def test_start_on_a_stop_is_a_state() -> None:
    p = PlantParams(theta0=math.pi / 2)
    assert Plant(p).y["theta"] == p.theta_max


def test_impact_at_the_stop_uses_the_restitution() -> None:
    p = PlantParams(theta0=math.radians(1.0), omega0=-2.0, restitution=0.5)
    plant = Plant(p)
    # Zero current: gravity and the initial rate carry it into the surface.
    traj = run_plant(plant, (0.0, 0.0, 0.0, 0.0), 0.02, h=1e-4)
    hit = int(np.argmax(traj[:, 0] <= 0.0))
    assert hit > 0
    speed_in = -traj[hit - 1, 1]
    assert traj[hit, 1] == pytest.approx(0.5 * speed_in, rel=0.05)


@pytest.mark.parametrize("restitution", [0.2, 0.5, 0.8])
@pytest.mark.parametrize("substep", [5e-4, 2.5e-4, 1e-4])
def test_the_bounces_end_in_rest_at_any_sub_step(substep: float, restitution: float) -> None:
    """Dropped onto the surface with no current, the capsule bounces and comes to rest:
    theta' exactly 0 and f_z = g, instead of the clamp's chatter (0.08 rad/s at 0.25 ms
    with e = 0.5), which the gyro and the accelerometer would report."""
    p = PlantParams(theta0=math.radians(20.0), restitution=restitution, substep_s=substep)
    plant = Plant(p)
    traj = run_plant(plant, (0.0, 0.0, 0.0, 0.0), 1.0, h=1e-3)
    assert np.any(traj[:, 1] > 0.0)  # it bounced
    assert plant.y["omega"] == 0.0 and plant.y["theta"] == p.theta_min
    assert plant.y["f_z"] == G and plant.y["f_x"] == 0.0
    a = -plant.model.mgL / plant.model.I_p  # the net acceleration into the stop at rest
    assert plant._rest_speed(lambda _th, _om: a, p.theta_min, substep) == pytest.approx(
        max(1e-3, restitution / (1 - restitution) * -a * substep)
    )


def test_specific_force_is_gravity_projection_at_rest() -> None:
    plant = Plant(PlantParams(theta0=math.pi / 2))
    run_plant(plant, (0.0, 0.0, 0.0, 0.0), 0.01)
    assert plant.y["f_x"] == pytest.approx(G)
    assert plant.y["f_z"] == pytest.approx(0.0, abs=1e-12)


def test_specific_force_includes_rigid_body_motion(model: PitchModel) -> None:
    plant = Plant(PlantParams(theta0=math.radians(40.0), omega0=3.0), model=model)
    run_plant(plant, diag(0.5), 0.001)
    th, om = plant.theta, plant.omega
    acc = pitch_rhs(0.0, (th, om), diag(0.5), model)[1]
    L = PlantParams().L
    assert plant.y["f_x"] == pytest.approx(G * math.sin(th) - L * om**2, rel=1e-12)
    assert plant.y["f_z"] == pytest.approx(G * math.cos(th) + L * acc, rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"alpha": -1.0}, "PlantParams.alpha"),
        ({"c_theta": float("nan")}, "PlantParams.c_theta"),
        ({"restitution": 1.5}, "PlantParams.restitution"),
        ({"substep_s": 0.0}, "PlantParams.substep_s"),
    ],
)
def test_non_physical_parameters_are_refused(kwargs: dict[str, float], needle: str) -> None:
    with pytest.raises(ValueError, match=needle) as exc:
        PlantParams(**kwargs)
    assert "accepted" in str(exc.value)


def test_negative_mass_is_refused() -> None:
    from capsule_cosim.components.geometry import CapsuleGeometry

    with pytest.raises(ValueError, match="mass"):
        CapsuleGeometry(mass=-1.0)


def test_nan_input_raises_naming_the_input() -> None:
    plant = Plant()
    plant.u["i3"] = float("nan")
    with pytest.raises(ValueError, match=r"input i3 = nan at t = 0\.250000 s"):
        plant.do_step(0.25, 1e-3)


def test_outputs_that_overflow_are_the_plants_error_not_the_sensors() -> None:
    """The centripetal term L omega^2 overflows for an absurd rate: the plant names its
    state, at set-up or at the step, before a sensor reads the infinity."""
    with pytest.raises(ValueError, match=r"outputs not finite at the initial state .*f_x = -inf"):
        Plant(PlantParams(omega0=1e300))
    plant = Plant(PlantParams(theta0=0.5))
    plant.omega = 1e160  # finite, but its square is not
    with pytest.raises(ValueError, match=r"outputs not finite at t = 0\.001 s: f_x = -inf"):
        plant.do_step(0.0, 1e-3)
