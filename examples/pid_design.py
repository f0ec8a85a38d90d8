"""Design of the PID controller of ``pid_controller.py`` from the linearised plant.

Run it to see the design (``python pid_design.py``); the defaults of
:class:`pid_controller.PidParams` are its figures, rounded. Everything comes from
capsule-cosim's own models; nothing is tuned on the simulation.

The loop, broken at the PID's command, at each operating point theta of the
0 -> 30 deg maneuver (the static balance on the diagonal pair):

* **plant and driver**: ``components.dynamics.actuated_jacobian`` at
  ``x0 = [theta, 0, i_eq(theta)]`` gives ``x' = A x + B u`` with x = [theta, omega, i];
  ``P(s) = [1 0 0] (sI - A)^-1 B`` from the command to the pitch;
* **the PID's sampling**: it samples at ``rate_hz`` and publishes its command at the
  end of its communication step, one period later (``z^-1``), held
  (zero-order hold ``(1 - e^{-sT}) / (sT)``);
* **the measurement**: whatever the scenario's camera and camera-only estimator do
  to the pitch (sample-and-hold at 30 Hz, polling at 50 Hz, any filter), measured as a
  frequency response ``M(jw)`` by running the registry's own Camera and
  CameraOnlyEstimator blocks, noise off, on sinusoids, in the master's exchange order
  (:func:`measurement_response`);
* **the controller**: ``s(theta) (Kp + Ki T z / (z - 1))`` on ``e = r - theta_hat``,
  with the schedule ``s`` of ``pid_controller.balance_slope`` (the derivative term is
  left out, see :func:`design`).

Gains by MIGO (M-constrained integral gain optimisation; Astrom and Hagglund, Advanced
PID Control, 2006, ch. 7): the largest integral gain Ki, over Kp, such that at every
operating point the loop is stable (Nyquist) and the maximum sensitivity
``Ms = max |1 / (1 + L)|`` is at most 1.4. The lightly damped pitch mode (zeta of a
few 1e-3) makes ``|L|`` peak at the mode (11 rad/s at 5 deg, 33 rad/s at 30 deg); Ms
bounds how close that resonance circle comes to -1.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import control
import numpy as np
from pid_controller import balance_slope

from capsule_cosim.components.dynamics import PitchModel, actuated_jacobian
from capsule_cosim.components.estimators import CameraOnlyEstimator
from capsule_cosim.components.parameters import (
    SETTLING_BAND_DEG,
    CameraOnlyParams,
    CameraParams,
    DriverParams,
    PlantParams,
)
from capsule_cosim.components.sensors import Camera

MS_MAX = 1.4
"""Maximum sensitivity allowed, 1 (Astrom and Hagglund's robust choice)."""
EXCITATION_DEG = SETTLING_BAND_DEG / 5.0
"""Largest excitation of the pitch mode by the prefilter, deg: a fifth of the settling band."""


def linear_plant(theta_ref: float) -> control.StateSpace:
    """Command u (A) to pitch (rad) of plant and driver, linearised at the static balance."""
    model = PitchModel.from_params(PlantParams(), tau_c=DriverParams().tau_c)
    i0 = model.equilibrium_current(theta_ref)
    A, B = actuated_jacobian(np.array([theta_ref, 0.0, i0]), model)
    return control.ss(A, B, [[1.0, 0.0, 0.0]], [[0.0]])


def measurement_response(
    w: np.ndarray,
    camera: CameraParams,
    estimator: CameraOnlyParams,
    rate_hz: float,
    base_step: float = 1e-3,
) -> np.ndarray:
    """Frequency response from the pitch to theta_hat at the PID's sample instants.

    The camera steps every ``base_step`` on the pitch held at each point, the
    estimator at its own period on the camera's output of the same point (the
    master's Gauss-Seidel order), and theta_hat is read at the PID's instants k/rate.
    For each frequency the first harmonic is fitted (least squares) over whole periods
    after a warm-up.

    Parameters
    ----------
    w : array
        Frequencies, rad/s.
    camera, estimator : CameraParams, CameraOnlyParams
        The scenario's camera and estimator (the camera's noise is switched off).
    rate_hz : float
        The PID's sample rate, Hz (a divisor of the estimator's rate).
    base_step : float
        Communication step of the camera, s.

    Returns
    -------
    array of complex, shape (2, len(w))
        ``M(jw)`` of theta_hat and of omega_hat: output = Re(M e^{jwt}) for
        theta = Re(e^{jwt}).
    """
    est_every = round(1.0 / (estimator.rate_hz * base_step))
    pid_every = round(1.0 / (rate_hz * base_step))
    out = np.empty((2, len(w)), dtype=complex)
    for j, wj in enumerate(w):
        cam = Camera(dataclasses.replace(camera, noise=0.0))
        est = CameraOnlyEstimator(estimator)
        period = 2.0 * math.pi / wj
        warm = 3.0
        span = period * max(2, math.ceil(2.0 / period))
        times, values = [], []
        for n in range(round((warm + span) / base_step)):
            t = n * base_step
            cam.set_inputs(theta=math.cos(wj * t))
            cam.do_step(t, base_step)
            if n % est_every == 0:
                est.set_inputs(theta_cam=cam.y["theta_cam"], frame=cam.y["frame"])
                est.do_step(t, est_every * base_step)
            if n % pid_every == 0 and t >= warm:
                times.append(t)
                values.append((est.y["theta_hat"], est.y["omega_hat"]))
        ts = np.array(times)
        X = np.column_stack([np.cos(wj * ts), -np.sin(wj * ts), np.ones_like(ts)])
        a, b, _ = np.linalg.lstsq(X, np.array(values), rcond=None)[0]
        out[:, j] = a + 1j * b
    return out


@dataclass(frozen=True)
class Design:
    """Result of :func:`design`.

    Attributes
    ----------
    kp : float
        Proportional gain, A/rad.
    ki : float
        Integral gain, A/(rad s).
    ref_bandwidth_rad_s : float
        Natural frequency of the reference prefilter, rad/s.
    ms : dict
        Maximum sensitivity at each design angle (deg -> 1).
    crossover_rad_s : dict
        Lowest frequency where ``|L| = 1`` at each design angle, rad/s.
    """

    kp: float
    ki: float
    ref_bandwidth_rad_s: float
    ms: dict[float, float]
    crossover_rad_s: dict[float, float]


def _interp_response(
    w: np.ndarray, coarse: np.ndarray, m: np.ndarray, nyquist: float
) -> np.ndarray:
    """``m`` (on ``coarse``) at ``w``, in magnitude and unwrapped phase.

    Below the first frequency theta_hat is the pitch a little late; above the last the
    phase goes on falling at the same rate (near the Nyquist frequency a fit of the
    sampled output is degenerate).
    """
    phase = np.unwrap(np.angle(m))
    slope = (phase[-1] - phase[-2]) / (coarse[-1] - coarse[-2])
    w_all = np.concatenate([[0.0], coarse, [nyquist]])
    mag = np.interp(w, w_all, np.concatenate([[1.0], np.abs(m), [abs(m[-1])]]))
    ph_end = phase[-1] + slope * (nyquist - coarse[-1])
    return mag * np.exp(1j * np.interp(w, w_all, np.concatenate([[0.0], phase, [ph_end]])))


class Loop:
    """The loop broken at the PID's command, ``L = s C(e^{jwT}) z^-1 ZOH P M``, at one angle.

    ``s`` is the gain schedule at that angle. Evaluated on a grid that resolves the
    lightly damped pitch mode (its resonance is ``zeta wn`` = 0.05 rad/s wide).
    """

    def __init__(self, theta: float, rate_hz: float, coarse: np.ndarray, m: np.ndarray) -> None:
        """``m``: :func:`measurement_response` on the frequencies ``coarse``."""
        self.T = 1.0 / rate_hz
        model = PitchModel.from_params(PlantParams())
        self.schedule = balance_slope(model, theta) / balance_slope(model, math.radians(30.0))
        plant = linear_plant(theta)
        self.wn = float(np.max(np.abs(np.linalg.eigvals(plant.A))[:2]))
        nyquist = math.pi / self.T
        self.w = np.unique(
            np.concatenate(
                [
                    np.geomspace(1e-3, nyquist, 4000),
                    np.linspace(0.97 * self.wn, 1.03 * self.wn, 12001),
                ]
            )
        )
        z = np.exp(1j * self.w * self.T)
        zoh = (1.0 - 1.0 / z) / (1j * self.w * self.T)
        p = np.asarray(plant(1j * self.w)).reshape(-1)
        path = p * zoh / z
        self.g = path * _interp_response(self.w, coarse, m[0], nyquist)
        self.g_omega = self.g * _interp_response(self.w, coarse, m[1] / m[0], nyquist)
        self.integrator = self.T * z / (z - 1.0)

    def loop(self, kp: float, ki: float, kd: float = 0.0) -> np.ndarray:
        """L(jw) for the gains at 30 deg."""
        return self.schedule * ((kp + ki * self.integrator) * self.g - kd * self.g_omega)

    def fits(self, kp: float, ki: float, kd: float = 0.0) -> tuple[bool, float]:
        """(stable and Ms <= MS_MAX, Ms).

        Nyquist: the integrator is the only open-loop pole on the stability boundary and
        none is outside, so arg(1 + L) must rise by exactly 90 deg from w = 0+ to the
        Nyquist frequency.
        """
        L = self.loop(kp, ki, kd)
        ms = float(np.max(1.0 / np.abs(1.0 + L)))
        rise = np.unwrap(np.angle(1.0 + L))
        stable = abs((rise[-1] - rise[0]) - math.pi / 2) < 0.3 and abs(L[-1]) < 0.5
        return bool(stable and ms <= MS_MAX), ms

    def crossover(self, kp: float, ki: float) -> float:
        """Lowest frequency with ``|L| < 1``, rad/s."""
        below = np.nonzero(np.abs(self.loop(kp, ki)) < 1.0)[0]
        return float(self.w[below[0]]) if below.size else math.nan


def _max_ki(loops: list[Loop], kp: float, kd: float = 0.0) -> float:
    """Largest Ki meeting the constraints at every angle (bisection), or 0."""

    def ok(ki: float) -> bool:
        return all(loop.fits(kp, ki, kd)[0] for loop in loops)

    lo, hi = 0.0, 0.05
    while ok(hi):
        lo, hi = hi, 2.0 * hi
        if hi > 1e3:
            return lo
    if lo == 0.0 and not ok(hi / 50.0):
        return 0.0
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def reference_bandwidth(theta0: float, theta_ref: float, tolerance: float) -> float:
    """Prefilter bandwidth w_r keeping the pitch mode's excitation below ``tolerance`` (rad).

    A critically damped prefilter's step of size D has its largest acceleration
    ``D w_r^2`` at the start, where the capsule, following quasi-statically, lags by
    about ``D (w_r / wn)^2`` and rings by as much. At the start of the 0 -> 30 deg
    maneuver wn is lowest (11 rad/s against 33 at 30 deg), so
    ``w_r = wn(theta0) sqrt(tolerance / D)``.
    """
    start = max(theta0, math.radians(1.0))  # at 0 deg the capsule rests on the stop
    wn = float(np.max(np.abs(np.linalg.eigvals(linear_plant(start).A))[:2]))
    return wn * math.sqrt(tolerance / abs(theta_ref - theta0))


def path_loops(
    path_deg: tuple[float, ...],
    rate_hz: float,
    camera: CameraParams | None = None,
    estimator: CameraOnlyParams | None = None,
) -> list[Loop]:
    """The :class:`Loop` at each angle (deg), with the measured estimator response."""
    nyquist = math.pi * rate_hz
    coarse = np.geomspace(0.3, 0.8 * nyquist, 50)
    m = measurement_response(
        coarse, camera or CameraParams(hold_rate_hz=30.0), estimator or CameraOnlyParams(), rate_hz
    )
    return [Loop(math.radians(a), rate_hz, coarse, m) for a in path_deg]


def _migo(loops: list[Loop], kd: float = 0.0) -> tuple[float, float]:
    """(Kp, Ki): the largest Ki over Kp (a 0.05 grid, then 0.005 around the best)."""
    kp = 0.0
    for step, span in ((0.05, 1.0), (0.005, 0.05)):
        kps = np.round(kp + np.arange(-span, span + step / 2, step), 4)
        kp = float(kps[int(np.argmax([_max_ki(loops, float(k), kd) for k in kps]))])
    return kp, _max_ki(loops, kp, kd)


def derivative_study(
    kds: tuple[float, ...] = (-0.005, -0.002, 0.002, 0.005),
    path_deg: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0),
) -> list[tuple[float, float, float]]:
    """(Kd, Kp, largest Ki) of the MIGO design with a derivative term on omega_hat.

    Ki = 0 means no gains meet the constraints at that Kd.
    """
    loops = path_loops(path_deg, 50.0)
    return [(kd, *_migo(loops, kd)) for kd in kds]


def design(
    path_deg: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0),
    rate_hz: float = 50.0,
    camera: CameraParams | None = None,
    estimator: CameraOnlyParams | None = None,
) -> Design:
    """Robust MIGO gains of the PI(D) over the 0 -> 30 deg path, and the prefilter.

    The linearised plant's static gain ``1 / balance_slope`` is 13 times larger near
    lift-off (5 deg) than at 30 deg, so the PID scales its gains by
    ``balance_slope(r) / balance_slope(30 deg)``; Kp and Ki (their values at 30 deg)
    give the largest Ki, over Kp, with the scheduled loop stable and Ms <= 1.4 at every
    angle of ``path_deg``.
    Kd = 0: :func:`derivative_study` shows what a derivative term on omega_hat would
    add (4 % more Ki at best, and no feasible gains at all from |Kd| = 0.005 A s/rad
    on). The prefilter keeps the
    excitation of the pitch mode below a fifth of the +-2.5 deg settling band
    (:func:`reference_bandwidth`).

    Parameters
    ----------
    path_deg : tuple of float
        Operating points where the constraints must hold, deg.
    rate_hz : float
        PID rate, Hz.
    camera, estimator : optional
        The scenario's camera and estimator parameters (default: the registry's, with
        the camera held at 30 Hz).

    Returns
    -------
    Design
        The gains and the figures of the loop.
    """
    loops = path_loops(path_deg, rate_hz, camera, estimator)
    kp, ki = _migo(loops)
    return Design(
        kp=kp,
        ki=ki,
        ref_bandwidth_rad_s=reference_bandwidth(
            0.0, math.radians(path_deg[-1]), math.radians(EXCITATION_DEG)
        ),
        ms={a: loop.fits(kp, ki)[1] for a, loop in zip(path_deg, loops, strict=True)},
        crossover_rad_s={
            a: loop.crossover(kp, ki) for a, loop in zip(path_deg, loops, strict=True)
        },
    )


if __name__ == "__main__":
    d = design()
    print(
        f"Kp = {d.kp:.3f} A/rad, Ki = {d.ki:.3f} A/(rad s), w_r = {d.ref_bandwidth_rad_s:.2f} rad/s"
    )
    for angle in d.ms:
        print(
            f"  {angle:4.0f} deg: Ms = {d.ms[angle]:.2f}, crossover {d.crossover_rad_s[angle]:.2f} rad/s"
        )
    print("with a derivative term on omega_hat (A s/rad):")
    for kd, kp, ki in derivative_study():
        print(f"  Kd = {kd:+.3f}: Kp = {kp:.3f}, Ki = {ki:.3f}")
