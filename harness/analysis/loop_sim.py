"""Linear mirror of the simulated loop, on its communication grid, for the lifted model.

:class:`LinearLoopSim` steps the blocks of :func:`components.closed_loop.run_closed_loop`
in the same Gauss-Seidel order and with the same sample clocks, linearised at the
loop's steady state: the command held over the period, or ramped from one publication
to the next (``command_ramp``), the computation delay, the
camera's frame acquisition, sample-and-hold and latency, the IMU's BLE latency (its
samples in flight are slots of the lifted state), the camera-only estimator's 50 Hz
polling, the EKF with given Kalman gains and its rigid-body accelerometer model, the
estimators' notch and critically damped low-pass on the published theta_hat, omega_hat
(their states and the held input are slots, updated at the estimator's own instants), and the
MPC's unconstrained gain with its input-disturbance estimate d as a state. Each
signal is a row over the lifted state, so one period of steps gives the monodromy
matrix.

Near the steady state the nonlinear parts of the blocks are inactive and left out:
the governed reference has reached theta_ref (constant), the MPC's constraints are
inactive, the disturbance estimate is in its at-rest branch, and the EKF's
chi-square gate accepts every accelerometer sample. Two perturbations serve the
margins: a gain on the command into the drivers, and an extra pure delay there
(exact for any delay: the delayed command switches inside a communication step, and
the drivers' first-order lag is integrated exactly across the switch).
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
from capsule_cosim.components.filters import feedback_filter_rest, feedback_filter_step
from capsule_cosim.components.parameters import EkfParams, G
from capsule_cosim.harness.analysis.linearise import equilibrium
from capsule_cosim.harness.analysis.loop_case import LoopCase
from capsule_cosim.harness.analysis.mpc_gain import MpcFeedback

Row = np.ndarray | None
Slot = tuple[str, Callable[[], "_Value"], Callable[["_Value"], None]]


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
        Age of theta_hat's information, s; with the low-pass, the mean delay of the
        filter's input (its age when fed plus half an estimator period of hold).
    omega_terms : list of (float, float)
        Camera-only without the low-pass: (weight 1/s, age s) of each held sample in
        omega_hat; EKF without it: [(1, age of the gyro sample)]; with the low-pass:
        [(1, theta_age)] (omega_hat is the filter's derivative state).
    filtered : bool
        theta_hat and omega_hat are the low-pass's output and derivative.
    """

    t: float
    theta_age: float
    omega_terms: list[tuple[float, float]]
    filtered: bool = False


def low_pass_step(
    cutoff_hz: float, dt: float, notch_hz: float = 0.0, notch_damping: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """(A (n, n), b (n,)) of :class:`components.filters.FeedbackFilter` over ``dt`` (s).

    :func:`components.filters.feedback_filter_step`: states ``[y, y']`` of the
    low-pass, then ``[q, q']`` of the notch if there is one, with the input x held:
    ``s+ = A s + b x``.
    """
    return feedback_filter_step(cutoff_hz, notch_hz, notch_damping, dt)


class LinearLoopSim:
    """Linear mirror of :func:`components.closed_loop.run_closed_loop` on its 1 ms grid.

    Every block keeps its event logic (the same :class:`SampleClock` instants, queues
    and frame counters); every signal is a row vector expressing its deviation from the
    steady state as a linear function of the lifted state at ``t_a``. Before ``t_a``
    only the structure (queues, counters, provenance) is tracked.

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
    input_delay : float
        Extra pure delay on the command into the drivers, s (>= 0), unknown to the MPC.
    """

    def __init__(
        self,
        case: LoopCase,
        fb: MpcFeedback,
        plant: PitchModel,
        ekf_gains: list[np.ndarray] | None,
        input_gain: float = 1.0,
        input_delay: float = 0.0,
    ) -> None:
        self.case = case
        self.fb = fb
        self.input_gain = input_gain
        h = case.step
        x0, _ = equilibrium(plant, fb.theta_op)
        A, _ = actuated_jacobian(x0, plant)
        self.a_row = A[1, :].copy()  # theta'' = a21 theta + a22 omega + a23 i
        self.tau_c = plant.tau_c
        self.decay = math.exp(-h / plant.tau_c)
        M = np.zeros((3, 3))
        M[:2, :2] = A[:2, :2]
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
        est = case.estimator
        self.frame_clock = SampleClock(c.frame_rate_hz)
        self.hold_clock = SampleClock(c.hold_rate_hz)
        self.imu_clock = SampleClock(case.imu.rate_hz)
        self.est_clock = SampleClock(est.rate_hz)
        self.ctl_clock = SampleClock(case.mpc.rate_hz, phase_s=case.mpc.control_start_s)
        self.is_ekf = isinstance(est, EkfParams)
        self.lever = float(est.lever_arm_m) if isinstance(est, EkfParams) else 0.0
        self.filtered = est.feedback_cutoff_hz > 0.0
        self.lp = (
            low_pass_step(
                est.feedback_cutoff_hz, 1.0 / est.rate_hz, est.notch_hz, est.notch_damping
            )
            if self.filtered
            else None
        )
        self.notched = self.filtered and est.notch_hz > 0.0
        # the filter's state at rest per unit of held input (the component's reset)
        self.lp_rest = feedback_filter_rest(1.0, 0.0, est.notch_hz if self.notched else 0.0)
        self.lp_started = False
        self._lp_age = 0.0
        self._lp_held_age = 0.0
        self.with_d = fb.d_gain > 0.0
        z = _Value(None)
        # plant, driver, controller
        self.theta, self.omega, self.i = z, z, z
        self.command, self.u_prev, self.d_hat = z, z, z
        self.pending: deque[tuple[float, _Value]] = deque()
        # a ramped command (command_ramp): the output written at the step's end, the
        # output the ramp to the present command started from, and its (from, to) s
        self.ramped = bool(case.mpc.command_ramp)
        self.out, self.ramp_start = z, z
        self.ramp_span: tuple[float, float] | None = None
        # extra input delay: (time the delayed command switches, value) in flight, and
        # the delayed command in force at the drivers
        self.input_delay = float(input_delay)
        self.delayed: deque[tuple[float, _Value]] = deque()
        self.applied = z
        # camera
        self.cam_last: _Value | None = None
        self.pipeline: deque[tuple[float, _Value]] = deque()
        self.published = 0
        self.theta_cam = z
        # imu: samples in flight over the BLE link, (publish time, (gyro, acc_x, acc_z))
        self.gyro, self.acc_x, self.acc_z = z, z, z
        self.imu_pipeline: deque[tuple[float, tuple[_Value, _Value, _Value]]] = deque()
        self.imu_delivered = 0
        # estimator: raw estimate (camera-only) or prior (EKF); published outputs
        self.last_frame = 0
        self.theta_hat, self.omega_hat, self.bias_hat = z, z, z
        self.theta_pub, self.omega_pub, self.lp_held = z, z, z
        self.notch_q, self.notch_dq = z, z  # the notch's states (with a notch)
        self.last_gyro: _Value | None = None
        self.samples: deque[tuple[float, _Value]] = deque(maxlen=getattr(est, "window", 2))
        # camera-only, velocity_window_s > 0: (poll instant, held theta_cam, frame > 0)
        self.velocity_window = float(getattr(est, "velocity_window_s", 0.0))
        self.held: deque[tuple[float, _Value, bool]] = deque()
        self._omega_terms: list[tuple[float, float]] = []
        self.gain_index = 0

    # ---- lifted state ---------------------------------------------------------------
    def _names(self) -> list[str]:
        """Stored scalar signals: only those the loop rewrites (a slot never written
        would keep its basis row and add a spurious eigenvalue 1)."""
        names = ["theta", "omega", "i", "command", "u_prev", "theta_cam", "theta_pub", "omega_pub"]
        if self.with_d:
            names.append("d_hat")
        if self.ramped:
            names += ["out", "ramp_start"]
        if self.filtered:
            names.append("lp_held")
        if self.notched:
            names += ["notch_q", "notch_dq"]
        elif not (self.is_ekf or self.filtered):
            names.append("omega_hat")  # held between frames, copied to omega_pub
        if self.is_ekf:  # the camera-only estimator reads neither the IMU nor a bias
            names += ["gyro", "acc_x", "acc_z", "bias_hat", "theta_hat"]
            if self.lever > 0.0 and self.last_gyro is not None:
                names.append("last_gyro")
        return names

    def slots(self) -> list[Slot]:
        """(name, getter, setter) of every stored signal, in canonical order."""
        s: list[Slot] = []

        def attr(name: str) -> None:
            s.append((name, lambda: getattr(self, name), lambda v: setattr(self, name, v)))

        for name in self._names():
            attr(name)
        if self.cam_last is not None:
            attr("cam_last")
        if self.input_delay > 0.0:
            attr("applied")
        for label, q in (
            ("pipeline", self.pipeline),
            ("pending", self.pending),
            ("samples", self.samples),
            ("delayed", self.delayed),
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
        for k in range(len(self.held) if not self.filtered else 0):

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
        return np.array([get().row for _, get, _ in self.slots()])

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
        self._driver_plant(t, h)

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
            elif self.filtered:
                if self.published > 0:
                    self._low_pass(self.theta_cam, instant - self.theta_cam.t_acq)
            else:
                self._camera_only_step(instant)

    def _low_pass(self, x: _Value, age: float) -> None:
        """:meth:`components.filters.FeedbackFilter.update` at an estimator instant:
        integrate the input held since the last update, then hold ``x`` (``age``: how
        old its information is now, s, for the equivalent-delay records)."""
        if not self.lp_started:  # the component starts the filter at rest at its first input
            self.lp_started = True
            new = [_Value(self.lin((float(c), x))) for c in self.lp_rest]
        else:
            A, b = self.lp  # type: ignore[misc]
            states = [self.theta_pub, self.omega_pub]
            if self.notched:
                states += [self.notch_q, self.notch_dq]
            u = self.lp_held
            new = [
                _Value(self.lin(*((A[r, c], v) for c, v in enumerate(states)), (b[r], u)))
                for r in range(len(states))
            ]
        self.theta_pub, self.omega_pub = new[0], new[1]
        if self.notched:
            self.notch_q, self.notch_dq = new[2], new[3]
        self._lp_age = self._lp_held_age
        self.lp_held = _Value(x.row)
        self._lp_held_age = age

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
        """One poll of :class:`components.estimators.CameraOnlyEstimator` (no low-pass)."""
        window = self.velocity_window
        if window > 0.0:
            self._held_difference(instant, window)
        if self.published != self.last_frame:
            self.last_frame = self.published
            self.theta_pub = self.theta_cam
            if window == 0.0:  # least-squares slope over the frames' poll instants
                self.samples.append((instant, self.theta_cam))
                if len(self.samples) >= 2:
                    ts = np.array([s[0] for s in self.samples])
                    ts = ts - ts.mean()
                    w = ts / (ts @ ts)
                    pairs = list(zip(w, self.samples, strict=True))
                    self.omega_hat = _Value(self.lin(*((float(wk), s[1]) for wk, s in pairs)))
                    self._omega_terms = [(float(wk), s[1].t_acq) for wk, s in pairs]
        self.omega_pub = self.omega_hat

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
        accelerometer (rigid-body model: the tangential term L omega' from the
        differenced gyro) and the camera when a new frame arrived, publish (through the
        low-pass), then propagate to the next sample with the gyro sample."""
        assert isinstance(self.case.estimator, EkfParams)
        if self.imu_delivered == 0:
            return  # the component keeps its initial prior until an IMU sample arrives
        rate = self.case.estimator.rate_hz
        dt = 1.0 / rate
        th0 = self.theta0
        last, self.last_gyro = self.last_gyro, self.gyro
        # accelerometer update, H = [[g cos th0, 0], [-g sin th0, 0]] at rest; the
        # innovation of acc_z subtracts L omega' = L rate (y_g,k - y_g,k-1)
        K = self._ekf_gain("acc", dt)
        Ha = (G * math.cos(th0), -G * math.sin(th0))
        comp = self.lever * rate if last is not None else 0.0
        new = []
        for r, base in ((0, self.theta_hat), (1, self.bias_hat)):
            k0, k1 = float(K[r, 0]), float(K[r, 1])
            terms: list[tuple[float, _Value]] = [
                (1.0, base),
                (k0, self.acc_x),
                (k1, self.acc_z),
                (-k0 * Ha[0] - k1 * Ha[1], self.theta_hat),
            ]
            if comp:
                terms += [(-k1 * comp, self.gyro), (k1 * comp, last)]  # type: ignore[list-item]
            new.append(_Value(self.lin(*terms)))
        self.theta_hat, self.bias_hat = new
        if self.published != self.last_frame:
            self.last_frame = self.published
            Kc = self._ekf_gain("cam", dt)
            th, b = self.theta_hat, self.bias_hat
            k0, k1 = float(Kc[0, 0]), float(Kc[1, 0])
            self.theta_hat = _Value(self.lin((1.0 - k0, th), (k0, self.theta_cam)))
            self.bias_hat = _Value(self.lin((1.0, b), (-k1, th), (k1, self.theta_cam)))
        # publish the posterior at t_k: its information is about an IMU latency plus
        # half a sample old (the gyro integrated over the last interval)
        post = _Value(self.theta_hat.row, t_src=instant)
        if self.filtered:
            self._low_pass(post, self.case.imu.latency_s + dt / 2)
        else:
            self.theta_pub = post
            self.omega_pub = _Value(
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
            if self.with_d:
                # at rest, off the stops: d <- d + g (i - i_eq(theta_hat) - d)
                g, s = fb.d_gain, fb.i_eq_slope
                self.d_hat = _Value(
                    self.lin((1.0 - g, self.d_hat), (g, self.i), (-g * s, self.theta_pub))
                )
            K = fb.K[0]
            cmd = _Value(
                self.lin(
                    (-float(K[0]), self.theta_pub),
                    (-float(K[1]), self.omega_pub),
                    (-float(K[2]), self.i),
                    (-fb.K_prev, self.u_prev),
                    (-fb.K_d if self.with_d else 0.0, self.d_hat),
                )
            )
            if self.recording and not self.numeric:
                self._record(instant)
            self.u_prev = cmd
            self.pending.append((instant + fb.delay, cmd))
        end = t + h
        while self.pending and self.pending[0][0] <= end + 1e-9:
            ready, self.command = self.pending.popleft()
            if self.ramped:  # from the output in force to the command, by the next one
                self.ramp_start = self.out
                self.ramp_span = (ready, ready + 1.0 / self.case.mpc.rate_hz)
            elif self.input_delay > 0.0:  # in force from t, at the drivers from t + delay
                self.delayed.append((t + self.input_delay, self.command))
        if self.ramped:
            self.out = self.command
            if self.ramp_span is not None:
                t0, t1 = self.ramp_span
                frac = min(max((end - t0) / (t1 - t0), 0.0), 1.0)
                self.out = _Value(self.lin((1.0 - frac, self.ramp_start), (frac, self.command)))
            if self.input_delay > 0.0:  # a new output every step, each delayed
                self.delayed.append((t + self.input_delay, self.out))

    def _record(self, instant: float) -> None:
        if self.filtered:
            dt = 1.0 / self.case.estimator.rate_hz
            age = self._lp_age + dt / 2
            rec = MeasurementRecord(instant, age, [(1.0, age)], filtered=True)
        elif self.is_ekf:
            dt = 1.0 / self.case.estimator.rate_hz
            rec = MeasurementRecord(
                instant,
                instant - self.theta_pub.t_src + dt / 2,
                [(1.0, instant - self.omega_pub.t_src)],
            )
        else:
            rec = MeasurementRecord(
                instant,
                instant - self.theta_pub.t_acq,
                [(w, instant - ta) for w, ta in self._omega_terms],
            )
        self.records.append(rec)

    def _driver_plant(self, t: float, h: float) -> None:
        d = self.decay
        g = self.input_gain
        if self.input_delay <= 0.0:
            command = self.out if self.ramped else self.command
            i_new = _Value(self.lin((d, self.i), ((1.0 - d) * g, command)))
        else:
            # the delayed command in force from the step's start, and the one that
            # replaces it s into the step, if any (the drivers' lag is exact across it)
            while self.delayed and self.delayed[0][0] <= t + 1e-9:
                self.applied = self.delayed.popleft()[1]
            old = self.applied
            if self.delayed and self.delayed[0][0] < t + h - 1e-9:
                s = self.delayed[0][0] - t
                new = self.applied = self.delayed.popleft()[1]
                late = math.exp(-(h - s) / self.tau_c)
                a_new, a_old = 1.0 - late, late * (1.0 - math.exp(-s / self.tau_c))
            else:
                new, a_new, a_old = old, 0.0, 1.0 - d
            i_new = _Value(self.lin((d, self.i), (a_new * g, new), (a_old * g, old)))
        P, Gm = self.Phi2, self.Gam2
        th = _Value(self.lin((P[0, 0], self.theta), (P[0, 1], self.omega), (Gm[0], i_new)))
        om = _Value(self.lin((P[1, 0], self.theta), (P[1, 1], self.omega), (Gm[1], i_new)))
        self.theta, self.omega, self.i = th, om, i_new
