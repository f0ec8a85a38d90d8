"""Multi-rate scheduler on mock slaves: exact schedules, no drift, the exchange rule."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from fractions import Fraction

import pytest

from capsule_cosim.harness.master import (
    Execution,
    Link,
    MultiRateAlgorithm,
    ParamValue,
    Slave,
    TimeBase,
    TimeSeriesObserver,
    Variable,
    communication_points,
    format_seconds,
    gcd,
    to_fraction,
)

RATES = (1000, 50, 30, 10, 1)


class Mock(Slave):
    """Records every (t, h) and the inputs it steps on; output ``y`` = number of steps taken.

    Like an FMU, it keeps its inputs until they are set again (the master sets only
    changed ones)."""

    def __init__(self, name: str, n_inputs: int = 0) -> None:
        super().__init__(name)
        self.calls: list[tuple[float, float]] = []
        self.seen: list[list[float]] = []
        self.inputs_held: list[float] = [0.0] * n_inputs
        self.sets = 0
        self.gets = 0
        self.count = 0.0
        self._vars = {"y": Variable("y", "output", "Real", 0.0)}
        for k in range(n_inputs):
            self._vars[f"u{k}"] = Variable(f"u{k}", "input", "Real", 0.0)

    @property
    def variables(self) -> Mapping[str, Variable]:
        return self._vars

    def setup(self, start_values: Mapping[str, ParamValue], start_time: float) -> None:
        pass

    def set_inputs(self, values: Sequence[float]) -> None:
        self.inputs_held = list(values)
        self.sets += 1

    def do_step(self, t: float, h: float) -> None:
        self.seen.append(self.inputs_held)
        self.calls.append((t, h))
        self.count += 1

    def get_outputs(self) -> list[float]:
        self.gets += 1
        return [self.count]

    def set_value(self, name: str, value: float) -> None:
        pass

    def get_value(self, name: str) -> float:
        return self.count


def _execution(rates: Sequence[int]) -> tuple[Execution, list[Mock]]:
    mocks = [Mock(f"s{r}") for r in rates]
    for m in mocks:
        m.bind([], ["y"])
    alg = MultiRateAlgorithm(mocks, [Fraction(1, r) for r in rates], [])
    return Execution(alg), mocks


def test_exact_schedule_of_five_rates() -> None:
    ex, mocks = _execution(RATES)
    ex.run(Fraction(2))
    assert ex.timebase(Fraction(2)).base == Fraction(1, 3000)
    for r, m in zip(RATES, mocks, strict=True):
        assert len(m.calls) == 2 * r
        # every communication point is exactly k / r (correctly rounded), every step 1 / r
        assert [t for t, _ in m.calls] == [k / r for k in range(2 * r)]
        assert all(h == 1 / r for _, h in m.calls)


def test_order_at_shared_points_is_execution_order() -> None:
    tb = TimeBase(Fraction(1, 3000))
    periods = [tb.ticks(Fraction(1, r)) for r in RATES]
    points = dict(communication_points(periods, 0, 3000))
    assert points[0] == (0, 1, 2, 3, 4)
    assert points[300] == (0, 1, 2, 3)  # 0.1 s: 1 kHz, 50, 30, 10 Hz
    assert points[100] == (2,)  # 1/30 s: camera only
    assert points[60] == (0, 1)  # 0.02 s: 1 kHz and 50 Hz
    assert sum(1 for due in points.values() if 0 in due) == 1000


def test_no_drift_after_an_hour() -> None:
    """Schedule computed (not simulated): the camera's k-th point is exactly k/30 s."""
    tb = TimeBase(gcd(Fraction(1, r) for r in RATES))
    periods = [tb.ticks(Fraction(1, r)) for r in (50, 30, 10, 1)]
    stop = tb.ticks(Fraction(3600))
    k_cam = 0
    last = -1
    for tick, due in communication_points(periods, 0, stop + 1):
        if 1 in due:
            assert tb.exact(tick) == Fraction(k_cam, 30)
            assert tb.seconds(tick) == k_cam / 30
            k_cam += 1
        last = tick
    assert k_cam == 3600 * 30 + 1  # including t = 3600 s itself
    assert tb.seconds(last) == 3600.0
    assert tb.seconds(stop) == 3600.0


def test_last_step_is_shortened_to_the_stop_time() -> None:
    ex, mocks = _execution((10,))
    ex.run(Fraction(1, 4))
    assert [round(h, 12) for _, h in mocks[0].calls] == [0.1, 0.1, 0.05]


def test_exchange_rule_slow_source_fast_consumer() -> None:
    """A 25 ms source is seen by a 1 ms consumer only from the end of its step (minus
    the consumer's step); an equal-step source earlier in the order is seen at once."""
    src, fast, same = Mock("src"), Mock("fast", 1), Mock("same", 1)
    src.bind([], ["y"])
    fast.bind(["u0"], ["y"])
    same.bind(["u0"], ["y"])
    alg = MultiRateAlgorithm(
        [src, fast, same],
        [Fraction(1, 40), Fraction(1, 1000), Fraction(1, 40)],
        [Link(0, 0, 1, 0), Link(0, 0, 2, 0)],
    )
    Execution(alg).run(Fraction(1, 20))
    # src output after its k-th step is k (describing (k) * 25 ms)
    seen_fast = [v[0] for v in fast.seen]
    assert seen_fast[:24] == [0.0] * 24  # [0, 24) ms: initial output
    assert seen_fast[24:49] == [1.0] * 25  # from 24 ms (its step [24, 25) ends at 25 ms)
    assert seen_fast[49] == 2.0
    # the equal-step consumer sees src's output of the same point (Gauss-Seidel)
    assert [v[0] for v in same.seen] == [1.0, 2.0]
    # inputs are set only when they change: the fast consumer's three values
    assert fast.sets == 3 and len(fast.seen) == 50


def test_observer_records_at_its_period() -> None:
    ex, _ = _execution((1000, 30))
    obs = TimeSeriesObserver(["s30.y"], Fraction(1, 10))
    obs.bind(ex.algorithm)
    ex.observers.append(obs)
    ex.run(Fraction(1))
    assert obs.time == [k / 10 for k in range(11)]
    assert obs.arrays()["s30.y"][-1] == 30.0


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("0.001", Fraction(1, 1000)),
        ("0.03333333333333333", Fraction(1, 30)),
        ("0.125", Fraction(1, 8)),
    ],
)
def test_decimal_times_read_back_exactly(text: str, value: Fraction) -> None:
    assert to_fraction(text) == value
    assert to_fraction(format_seconds(value)) == value


def test_unrepresentable_time_is_refused() -> None:
    with pytest.raises(ValueError, match="not a rational"):
        to_fraction("0.0031415926535897")
    with pytest.raises(ValueError, match="not finite"):
        to_fraction("inf")


def test_a_rate_is_refused_for_what_it_is() -> None:
    from capsule_cosim.harness.master.timebase import rate_to_period

    assert rate_to_period(30.0) == Fraction(1, 30)
    with pytest.raises(ValueError, match=r"rate 1e-300 Hz is below the resolution .* 1/1000000"):
        rate_to_period(1e-300)
    for bad in (0.0, -2.0):
        with pytest.raises(ValueError, match=rf"rate {bad!r} Hz is not positive"):
            rate_to_period(bad)


@pytest.mark.parametrize("periods", [(1, 20, 20, 100), (3, 7, 11), (5,), (2, 70000)])
def test_replayed_schedule_equals_the_tick_by_tick_one(periods: tuple[int, ...]) -> None:
    from capsule_cosim.harness.master.timebase import _points

    for start, stop in ((0, 1000), (17, 2503)):
        replayed = list(communication_points(periods, start, stop))
        assert replayed == list(_points(periods, start, stop))
        assert replayed[0] == (start, tuple(range(len(periods))))


def test_outputs_are_read_only_when_needed() -> None:
    """A 1 ms source read by a 20 ms consumer is read once per consumer step; a source
    read by a faster consumer is read after every step (its previous outputs may be
    needed); outputs nobody reads are read only at set-up; an observer reads at its period."""
    fast, slow, lone = Mock("fast"), Mock("slow", 1), Mock("lone")
    ctl, drv = Mock("ctl"), Mock("drv", 1)
    for m in (fast, lone, ctl):
        m.bind([], ["y"])
    slow.bind(["u0"], ["y"])
    drv.bind(["u0"], ["y"])
    alg = MultiRateAlgorithm(
        [fast, slow, lone, ctl, drv],
        [Fraction(1, 1000), Fraction(1, 50), Fraction(1, 1000), Fraction(1, 40), Fraction(1, 1000)],
        [Link(0, 0, 1, 0), Link(3, 0, 4, 0)],
    )
    ex = Execution(alg)
    obs = TimeSeriesObserver(["lone.y"], Fraction(1, 10))
    obs.bind(alg)
    ex.observers.append(obs)
    ex.run(Fraction(1))
    assert fast.calls and len(fast.calls) == 1000
    assert fast.gets == 1 + 50  # set-up, then once per slow step
    assert [v[0] for v in slow.seen[:3]] == [1.0, 21.0, 41.0]  # as read eagerly (Gauss-Seidel)
    assert ctl.gets == 1 + 40  # feeds a faster consumer: read after every step
    assert lone.gets == 1 + 10  # only the observer's 10 rows after t = 0
    assert obs.arrays()["lone.y"].tolist() == [100.0 * k for k in range(11)]
