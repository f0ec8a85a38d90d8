"""Linear mirror of the simulated loop, on its communication grid, for the lifted model.

:class:`LinearLoopSim` steps the blocks of :func:`components.closed_loop.run_closed_loop`
in the same Gauss-Seidel order and with the same sample clocks: zero-order hold on the
command, the computation delay, the camera's frame acquisition, sample-and-hold and
latency, the IMU's BLE latency (its samples in flight are slots of the lifted state), the
50 Hz polling and velocity of the camera-only estimator (held-value difference over
``velocity_window_s``, or the least-squares slope over frames when it is 0, with the held
history in the lifted state), and the EKF with given Kalman gains. Each signal is a row
over the lifted state, so one period of steps gives the monodromy matrix.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from capsule_cosim.components.base import SampleClock, deliver
from capsule_cosim.components.dynamics import PitchModel, actuated_jacobian
from capsule_cosim.components.parameters import EkfParams, G
from capsule_cosim.harness.analysis.linearise import equilibrium
from capsule_cosim.harness.analysis.loop_case import LoopCase
from capsule_cosim.harness.analysis.mpc_gain import MpcFeedback

Row = np.ndarray | None


@dataclass
class _Value:
    """A signal value in the lifted model: a row over the basis, and where it came from."""

    row: Row
    t_acq: float = math.nan  # camera: acquisition time of the frame, s
    t_src: float = math.nan  # EKF / IMU: time of the source sample, s


@dataclass
class MeasurementRecord:
    """What the controller read at one MPC instant (for the equivalent-delay LTI model).

    Attributes
    ----------
    t : float
        MPC instant, s.
    theta_age : float
        Age of theta_hat's information, s.
    omega_terms : list of (float, float)
        Camera-only: (weight 1/s, age s) of each held sample in omega_hat: the
        difference over ``velocity_window_s`` (+1/dt on the newest held value, -1/dt on
        the one a window old) or, with window 0, the least-squares slope;
        EKF: [(1, age of the gyro sample)].
    """

    t: float
    theta_age: float
    omega_terms: list[tuple[float, float]]


class LinearLoopSim:
    """Linear mirror of :func:`components.closed_loop.run_closed_loop` on its 1 ms grid.

    Every block keeps its event logic (the same :class:`SampleClock` instants, queues
    and frame counters); every signal is a row vector expressing its deviation from the
    equilibrium as a linear function of the lifted state at ``t_a``. Before ``t_a`` only
    the structure (queues, counters, provenance) is tracked.

    Parameters
    ----------
    case : LoopCase
        The loop.
    fb : MpcFeedback
        The MPC's linear model; ``fb.theta_op`` is the operating point.
    plant : PitchModel
        The plant's model (linearised at theta_op).
    ekf_gains : list of ndarray or None
        Kalman gains of every EKF operation in order (None: the structure pass).
    input_gain : float
        Extra gain k on the plant input (the command into the drivers), 1.
    """

    def __init__(
        self,
        case: LoopCase,
        fb: MpcFeedback,
        plant: PitchModel,
        ekf_gains: list[np.ndarray] | None,
        input_gain: float = 1.0,
    ) -> None:
        self.case = case
        self.fb = fb
        self.input_gain = input_gain
        h = case.step
        x0, _ = equilibrium(plant, fb.theta_op)
        A, _ = actuated_jacobian(x0, plant)
        self.a_row = A[1, :].copy()  # theta'' = a21 theta + a22 omega + a23 i
        self.decay = math.exp(-h / plant.tau_c)
        Ac = A[:2, :2]
        M = np.zeros((3, 3))
        M[:2, :2] = Ac
        M[:2, 2] = A[:2, 2]
        E = expm(M * h)
        self.Phi2 = E[:2, :2]
        self.Gam2 = E[:2, 2]
        self.theta0 = fb.theta_op
        self.L = case.plant.L
        self.ekf_gains = ekf_gains
        self.ekf_ops: list[tuple[str, float]] = []  # recorded in the period (structure pass)
        self.records: list[MeasurementRecord] = []
        self.numeric = False
        self.recording = False

        c = case.camera
        self.frame_clock = SampleClock(c.frame_rate_hz)
        self.hold_clock = SampleClock(c.hold_rate_hz)
        self.imu_clock = SampleClock(case.imu.rate_hz)
        self.est_clock = SampleClock(case.estimator.rate_hz)
        self.ctl_clock = SampleClock(case.mpc.rate_hz, phase_s=case.mpc.control_start_s)
        self.is_ekf = isinstance(case.estimator, EkfParams)
        z = _Value(None)
        # plant, driver, controller
        self.theta, self.omega, self.i = z, z, z
        self.command, self.u_prev = z, z
        self.pending: deque[tuple[float, _Value]] = deque()
        # camera
        self.cam_last: _Value | None = None
        self.pipeline: deque[tuple[float, _Value]] = deque()
        self.published = 0
        self.theta_cam = z
        # imu: samples in flight over the BLE link, (publish time, (gyro, acc_x, acc_z))
        self.gyro, self.acc_x, self.acc_z = z, z, z
        self.imu_pipeline: deque[tuple[float, tuple[_Value, _Value, _Value]]] = deque()
        self.imu_delivered = 0
        # estimator
        self.last_frame = 0
        self.theta_hat, self.omega_hat, self.bias_hat = z, z, z
        self.theta_out = z  # EKF: the published estimate (theta_hat is its prior)
        self.samples: deque[tuple[float, _Value]] = deque(
            maxlen=getattr(case.estimator, "window", 2)
        )
        # camera-only, velocity_window_s > 0: (poll instant, held theta_cam, frame > 0)
        self.velocity_window = float(getattr(case.estimator, "velocity_window_s", 0.0))
        self.held: deque[tuple[float, _Value, bool]] = deque()
        self._omega_terms: list[tuple[float, float]] = []
        self.gain_index = 0

    # ---- lifted state ---------------------------------------------------------------
    def slots(self) -> list[tuple[str, Callable[[], _Value], Callable[[_Value], None]]]:
        """(name, getter, setter) of every stored signal, in canonical order."""
        s: list[tuple[str, Callable[[], _Value], Callable[[_Value], None]]] = []

        def attr(name: str) -> None:
            s.append((name, lambda: getattr(self, name), lambda v: setattr(self, name, v)))

        names = ["theta", "omega", "i", "command", "u_prev", "theta_cam", "theta_hat", "omega_hat"]
        if self.is_ekf:  # the camera-only estimator reads neither the IMU nor a bias
            names += ["gyro", "acc_x", "acc_z", "bias_hat", "theta_out"]
        for name in names:
            attr(name)
        if self.cam_last is not None:
            s.append(("cam_last", lambda: self.cam_last, lambda v: setattr(self, "cam_last", v)))  # type: ignore[arg-type, return-value]
        for label, q in (
            ("pipeline", self.pipeline),
            ("pending", self.pending),
            ("samples", self.samples),
        ):
            for k in range(len(q)):

                def get(q: deque[tuple[float, _Value]] = q, k: int = k) -> _Value:
                    return q[k][1]

                def put(v: _Value, q: deque[tuple[float, _Value]] = q, k: int = k) -> None:
                    q[k] = (q[k][0], v)

                s.append((f"{label}[{k}]", get, put))
        for k in range(len(self.imu_pipeline) if self.is_ekf else 0):
            for j, channel in enumerate(("gyro", "acc_x", "acc_z")):

                def get_imu(k: int = k, j: int = j) -> _Value:
                    return self.imu_pipeline[k][1][j]

                def put_imu(v: _Value, k: int = k, j: int = j) -> None:
                    t_pub, sample = self.imu_pipeline[k]
                    values = list(sample)
                    values[j] = v
                    self.imu_pipeline[k] = (t_pub, (values[0], values[1], values[2]))

                s.append((f"imu_pipeline[{k}].{channel}", get_imu, put_imu))
        for k in range(len(self.held)):

            def get_held(k: int = k) -> _Value:
                return self.held[k][1]

            def put_held(v: _Value, k: int = k) -> None:
                t_k, _, valid = self.held[k]
                self.held[k] = (t_k, v, valid)

            s.append((f"held[{k}]", get_held, put_held))
        return s

    def start_numeric(self) -> list[str]:
        """Give every stored signal a unit basis row; returns the state names."""
        slots = self.slots()
        n = len(slots)
        for k, (_, get, put) in enumerate(slots):
            v = get()
            row = np.zeros(n)
            row[k] = 1.0
            put(_Value(row, v.t_acq, v.t_src))
        self.n = n
        self.numeric = True
        return [name for name, _, _ in slots]

    def read_state(self) -> np.ndarray:
        """Rows of every stored signal in canonical order: the monodromy matrix."""
        rows = [get().row for _, get, _ in self.slots()]
        return np.array(rows)

    # ---- helpers ----------------------------------------------------------------------
    def lin(self, *terms: tuple[float, _Value]) -> Row:
        if not self.numeric:
            return None
        out = np.zeros(self.n)
        for c, v in terms:
            if c != 0.0:
                out = out + c * v.row  # type: ignore[operator]
        return out

    # ---- one communication step (same order as run_closed_loop) ---------------------
    def step(self, t: float) -> None:
        h = self.case.step
        self._imu(t, h)
        self._camera(t, h)
        self._estimator(t, h)
        self._controller(t, h)
        self._driver_plant()

    def _imu(self, t: float, h: float) -> None:
        th0 = self.theta0
        for instant in self.imu_clock.due(t, h):
            a = self.a_row
            gyro = _Value(self.lin((1.0, self.omega)), t_src=t)
            acc_x = _Value(self.lin((G * math.cos(th0), self.theta)), t_src=t)
            acc_z = _Value(
                self.lin(
                    (-G * math.sin(th0) + self.L * a[0], self.theta),
                    (self.L * a[1], self.omega),
                    (self.L * a[2], self.i),
                ),
                t_src=t,
            )
            self.imu_pipeline.append((instant + self.case.imu.latency_s, (gyro, acc_x, acc_z)))
        for gyro, acc_x, acc_z in deliver(self.imu_pipeline, t):
            self.gyro, self.acc_x, self.acc_z = gyro, acc_x, acc_z
            self.imu_delivered += 1

    def _camera(self, t: float, h: float) -> None:
        lat = self.case.camera.latency_s
        frames = list(self.frame_clock.due(t, h))
        holds = list(self.hold_clock.due(t, h))
        fi = 0
        for th in holds:
            while fi < len(frames) and frames[fi] <= th + 1e-9:
                self.cam_last = _Value(self.lin((1.0, self.theta)), t_acq=t)
                fi += 1
            if self.cam_last is None:
                self.cam_last = _Value(self.lin((1.0, self.theta)), t_acq=t)
            self.pipeline.append((th + lat, self.cam_last))
        while fi < len(frames):
            self.cam_last = _Value(self.lin((1.0, self.theta)), t_acq=t)
            fi += 1
        for v in deliver(self.pipeline, t):
            self.published += 1
            self.theta_cam = v

    def _estimator(self, t: float, h: float) -> None:
        for instant in self.est_clock.due(t, h):
            if self.is_ekf:
                self._ekf_step(instant)
            else:
                self._camera_only_step(instant)

    def _held_difference(self, instant: float, window: float) -> None:
        """:meth:`CameraOnlyEstimator._difference`: omega_hat from the held camera value
        now and the newest one at least one window old (``frame > 0`` for both)."""
        held = self.held
        held.append((instant, self.theta_cam, self.published > 0))
        while len(held) > 1 and held[1][0] <= instant - window + 1e-9:
            held.popleft()
        t0, v0, ok0 = held[0]
        if instant - t0 >= window - 1e-9 and ok0 and self.published > 0:
            dt = instant - t0
            self.omega_hat = _Value(self.lin((1.0 / dt, self.theta_cam), (-1.0 / dt, v0)))
            self._omega_terms = [(1.0 / dt, self.theta_cam.t_acq), (-1.0 / dt, v0.t_acq)]

    def _camera_only_step(self, instant: float) -> None:
        """One poll of :class:`components.estimators.CameraOnlyEstimator`."""
        window = self.velocity_window
        if window > 0.0:
            self._held_difference(instant, window)
        if self.published == self.last_frame:
            return
        self.last_frame = self.published
        self.theta_hat = self.theta_cam
        if window > 0.0:
            return  # the frame samples only feed the least-squares slope (window = 0)
        self.samples.append((instant, self.theta_cam))
        if len(self.samples) >= 2:
            ts = np.array([s[0] for s in self.samples])
            ts = ts - ts.mean()
            w = ts / (ts @ ts)
            v = _Value(
                self.lin(*((float(wk), s[1]) for wk, s in zip(w, self.samples, strict=True)))
            )
            v.t_src = math.nan
            self.omega_hat = v
            self._omega_terms = [
                (float(wk), s[1].t_acq) for wk, s in zip(w, self.samples, strict=True)
            ]

    def _ekf_gain(self, kind: str, dt: float) -> np.ndarray:
        if self.recording and not self.numeric:
            self.ekf_ops.append((kind, dt))
        if not self.numeric or self.ekf_gains is None:
            return np.zeros((2, 2))
        g = self.ekf_gains[self.gain_index]
        self.gain_index += 1
        return g

    def _ekf_step(self, instant: float) -> None:
        """One sample of :class:`components.estimators.Ekf`: correct the prior with the
        accelerometer (and the camera when a new frame arrived), publish, then propagate
        to the next sample with the gyro sample (the order of the component)."""
        assert isinstance(self.case.estimator, EkfParams)
        if self.imu_delivered == 0:
            return  # the component keeps its initial prior until an IMU sample arrives
        dt = 1.0 / self.case.estimator.rate_hz
        th0 = self.theta0
        # accelerometer update, H = [[g cos th0, 0], [-g sin th0, 0]]
        K = self._ekf_gain("acc", dt)
        Ha = (G * math.cos(th0), -G * math.sin(th0))
        innov = [(self.acc_x, Ha[0]), (self.acc_z, Ha[1])]
        new = []
        for r, base in ((0, self.theta_hat), (1, self.bias_hat)):
            terms: list[tuple[float, _Value]] = [(1.0, base)]
            for j, (z, hj) in enumerate(innov):
                terms.append((float(K[r, j]), z))
                terms.append((-float(K[r, j]) * hj, self.theta_hat))
            new.append(_Value(self.lin(*terms)))
        self.theta_hat, self.bias_hat = new
        if self.published != self.last_frame:
            self.last_frame = self.published
            Kc = self._ekf_gain("cam", dt)
            th, b = self.theta_hat, self.bias_hat
            k0, k1 = float(Kc[0, 0]), float(Kc[1, 0])
            self.theta_hat = _Value(self.lin((1.0 - k0, th), (k0, self.theta_cam)))
            self.bias_hat = _Value(self.lin((1.0, b), (-k1, th), (k1, self.theta_cam)))
        # publish the posterior at t_k
        self.theta_out = _Value(self.theta_hat.row, t_src=instant)
        self.omega_hat = _Value(
            self.lin((1.0, self.gyro), (-1.0, self.bias_hat)), t_src=self.gyro.t_src
        )
        # propagate: theta <- theta + dt (y_g - b), b <- b
        self._ekf_gain("predict", dt)
        self.theta_hat = _Value(
            self.lin((1.0, self.theta_hat), (-dt, self.bias_hat), (dt, self.gyro))
        )

    def _controller(self, t: float, h: float) -> None:
        fb = self.fb
        for instant in self.ctl_clock.due(t, h):
            K = fb.K[0]
            cmd = _Value(
                self.lin(
                    (-float(K[0]), self.theta_out if self.is_ekf else self.theta_hat),
                    (-float(K[1]), self.omega_hat),
                    (-float(K[2]), self.i),
                    (-fb.K_prev, self.u_prev),
                )
            )
            if self.recording and not self.numeric:
                self._record(instant)
            self.u_prev = cmd
            self.pending.append((instant + fb.delay, cmd))
        end = t + h
        while self.pending and self.pending[0][0] <= end + 1e-9:
            self.command = self.pending.popleft()[1]

    def _record(self, instant: float) -> None:
        if self.is_ekf:
            dt = 1.0 / self.case.estimator.rate_hz
            rec = MeasurementRecord(
                instant,
                instant - self.theta_out.t_src + dt / 2,
                [(1.0, instant - self.omega_hat.t_src)],
            )
        else:
            rec = MeasurementRecord(
                instant,
                instant - self.theta_hat.t_acq,
                [(w, instant - ta) for w, ta in self._omega_terms],
            )
        self.records.append(rec)

    def _driver_plant(self) -> None:
        d = self.decay
        g = self.input_gain
        i_new = _Value(self.lin((d, self.i), ((1.0 - d) * g, self.command)))
        P, Gm = self.Phi2, self.Gam2
        th = _Value(self.lin((P[0, 0], self.theta), (P[0, 1], self.omega), (Gm[0], i_new)))
        om = _Value(self.lin((P[1, 0], self.theta), (P[1, 1], self.omega), (Gm[1], i_new)))
        self.theta, self.omega, self.i = th, om, i_new
