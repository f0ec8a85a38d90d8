"""The master's exchange orders on mock slaves: Gauss-Seidel and Jacobi's transfer rule."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from fractions import Fraction

import pytest

from capsule_cosim.harness.master import (
    Execution,
    Link,
    MultiRateAlgorithm,
    ScheduledEvents,
    Slave,
    SlaveError,
    TimedEvent,
    TimeError,
    TimeSeriesObserver,
    Variable,
)


class Counter(Slave):
    """Output ``y`` = number of steps taken; input ``x`` recorded at every step."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.n = 0
        self.seen: list[tuple[float, float]] = []

    @property
    def variables(self) -> Mapping[str, Variable]:
        return {"x": Variable("x", "input", "Real", 0.0), "y": Variable("y", "output", "Real", 0.0)}

    def setup(self, start_values: Mapping[str, object], start_time: float) -> None:
        self.n = 0

    def set_inputs(self, values: Sequence[float]) -> None:
        self._x = values[0] if values else 0.0

    def do_step(self, t: float, h: float) -> None:
        self.seen.append((t, self._x if self.inputs else 0.0))
        self.n += 1

    def get_outputs(self) -> list[float]:
        return [float(self.n)]

    def set_value(self, name: str, value: float) -> None:
        raise KeyError(name)

    def get_value(self, name: str) -> float:
        return float(self.n)


def _chain(
    steps: Sequence[Fraction], exchange: str, stop: Fraction = Fraction(1, 10)
) -> list[Counter]:
    """A -> B, run to ``stop`` s; returns the slaves."""
    a, b = Counter("a"), Counter("b")
    a.bind([], ["y"])
    b.bind(["x"], ["y"])
    alg = MultiRateAlgorithm([a, b], steps, [Link(0, 0, 1, 0)], exchange)  # type: ignore[arg-type]
    Execution(alg).run(stop)
    return [a, b]


def test_gauss_seidel_reads_the_source_of_the_same_point() -> None:
    """Equal steps: B at t sees A's output after A's step at t (A stepped first)."""
    _, b = _chain([Fraction(1, 100)] * 2, "gauss-seidel")
    assert [x for _, x in b.seen] == [float(k) for k in range(1, 11)]


def test_jacobi_reads_the_source_one_step_late() -> None:
    """Equal steps: B at t sees A's output describing t (the step before)."""
    _, b = _chain([Fraction(1, 100)] * 2, "jacobi")
    assert [x for _, x in b.seen] == [float(k) for k in range(10)]


def test_jacobi_crosses_a_link_at_the_lcm_of_its_steps() -> None:
    """Steps 20 ms -> 25 ms: a value crosses at multiples of 100 ms only (libcosim's rule)."""
    _, b = _chain([Fraction(1, 50), Fraction(1, 40)], "jacobi", Fraction(3, 10))
    # A's output at 0.1 s (5 steps) is visible from B's step at 0.1 s until 0.2 s.
    expected = [0.0] * 4 + [5.0] * 4 + [10.0] * 4
    assert [x for _, x in b.seen] == expected


def test_gauss_seidel_holds_a_slower_source_until_its_step_ends() -> None:
    """Steps 25 ms -> 10 ms: B reads A's output describing the latest time <= its step end."""
    _, b = _chain([Fraction(1, 40), Fraction(1, 100)], "gauss-seidel")
    # A's k-th output describes 25 k ms; B's step [10 j, 10 j + 10) ms reads the latest
    # k with 25 k <= 10 j + 10.
    assert [x for _, x in b.seen] == [float((10 * j + 10) // 25) for j in range(10)]


def test_unknown_exchange_is_refused() -> None:
    with pytest.raises(ValueError, match="exchange 'sideways'"):
        _chain([Fraction(1, 100)] * 2, "sideways")


def test_event_before_the_start_is_a_clear_error() -> None:
    a = Counter("a")
    a.bind([], ["y"])
    alg = MultiRateAlgorithm([a], [Fraction(1, 100)], [])
    obs = TimeSeriesObserver(["a.y"], Fraction(1, 100))
    obs.bind(alg)
    ex = Execution(
        alg,
        start_time=Fraction(1),
        observers=[obs],
        manipulators=[ScheduledEvents([TimedEvent(Fraction(1, 2), "a.y", "override", 3.0)])],
    )
    with pytest.raises(TimeError, match=r"event time 0\.5 s is before the start time 1(\.0)? s"):
        ex.run(Fraction(2))


class NanAfter(Counter):
    """A Counter whose output turns NaN after three steps."""

    def get_outputs(self) -> list[float]:
        return [float("nan") if self.n > 3 else float(self.n)]


class RefusesNan(Counter):
    """A consumer that refuses a non-finite input, as the package's components do."""

    def do_step(self, t: float, h: float) -> None:
        if self._x != self._x:
            raise SlaveError(self.name, t, f"input x = {self._x} at t = {t} s is not finite")
        super().do_step(t, h)


@pytest.mark.parametrize("exchange", ["gauss-seidel", "jacobi"])
def test_a_non_finite_value_is_blamed_on_the_slave_that_produced_it(exchange: str) -> None:
    a, b = NanAfter("src"), RefusesNan("dst")
    a.bind([], ["y"])
    b.bind(["x"], ["y"])
    alg = MultiRateAlgorithm(  # type: ignore[arg-type]
        [a, b], [Fraction(1, 100)] * 2, [Link(0, 0, 1, 0)], exchange
    )
    with pytest.raises(SlaveError) as err:
        Execution(alg).run(Fraction(1, 10))
    assert err.value.component == "src"
    assert "output y = nan is not finite (read by dst.x)" in str(err.value)


def test_a_consumers_own_failure_stays_its_own() -> None:
    class FailsAtThree(Counter):
        def do_step(self, t: float, h: float) -> None:
            if self.n == 3:
                raise SlaveError(self.name, t, "its own fault")
            super().do_step(t, h)

    a, b = Counter("src"), FailsAtThree("dst")
    a.bind([], ["y"])
    b.bind(["x"], ["y"])
    alg = MultiRateAlgorithm(  # type: ignore[arg-type]
        [a, b], [Fraction(1, 100)] * 2, [Link(0, 0, 1, 0)]
    )
    with pytest.raises(SlaveError) as err:
        Execution(alg).run(Fraction(1, 10))
    assert err.value.component == "dst" and "its own fault" in str(err.value)


def _slow_to_fast(
    exchange: str, events: Sequence[TimedEvent]
) -> tuple[Counter, dict[float, float]]:
    """A (20 ms) -> B (1 ms) with ``events``, run to 0.25 s; returns B and the recorded a.y."""
    a, b = Counter("a"), Counter("b")
    a.bind([], ["y"])
    b.bind(["x"], ["y"])
    alg = MultiRateAlgorithm(  # type: ignore[arg-type]
        [a, b], [Fraction(1, 50), Fraction(1, 1000)], [Link(0, 0, 1, 0)], exchange
    )
    obs = TimeSeriesObserver(["a.y"], Fraction(1, 1000))
    obs.bind(alg)
    Execution(alg, observers=[obs], manipulators=[ScheduledEvents(events)]).run(Fraction(1, 4))
    return b, {round(t, 6): row[0] for t, row in zip(obs.time, obs.rows, strict=True)}


@pytest.mark.parametrize("exchange", ["gauss-seidel", "jacobi"])
def test_a_released_output_is_the_slaves_own_again_at_the_release(exchange: str) -> None:
    """Released at 0.2 s, on A's grid: the row at 0.2 s and B's steps from 0.2 s read A's
    own output describing 0.2 s (10 steps), not the overridden value for one more step of A."""
    events = [
        TimedEvent(Fraction(1, 10), "a.y", "override", 99.0),
        TimedEvent(Fraction(1, 5), "a.y", "release"),
    ]
    b, rows = _slow_to_fast(exchange, events)
    assert rows[0.199] == 99.0 and rows[0.2] == 10.0
    seen = dict(b.seen)
    assert seen[0.199] == 99.0
    # (in Gauss-Seidel order B's step at 0.219 s reads A's next output, of 0.22 s)
    assert [seen[round(0.2 + k / 1000, 6)] for k in range(19)] == [10.0] * 19


@pytest.mark.parametrize("start", [Fraction(1, 10), Fraction(21, 200)])
def test_a_release_inside_the_sources_step_gives_its_own_output_back(start: Fraction) -> None:
    """Released at 0.21 s, inside A's step [0.2, 0.22): in Gauss-Seidel order B's steps up
    to 0.219 s read A's own output describing 0.2 s (10 steps), where the override had
    stood, and the recorder A's own output (11 steps, of its step in progress). An
    override begun inside A's step (0.105 s) is released alike."""
    events = [
        TimedEvent(start, "a.y", "override", 99.0),
        TimedEvent(Fraction(21, 100), "a.y", "release"),
    ]
    b, rows = _slow_to_fast("gauss-seidel", events)
    seen = dict(b.seen)
    assert seen[0.209] == 99.0 and rows[0.209] == 99.0
    assert [seen[round(0.21 + k / 1000, 6)] for k in range(9)] == [10.0] * 9
    assert seen[0.219] == 11.0  # A's next output, of 0.22 s (rule 1)
    assert rows[0.21] == 11.0


@pytest.mark.parametrize("exchange", ["gauss-seidel", "jacobi"])
def test_a_frozen_input_keeps_the_value_it_reads(exchange: str) -> None:
    """Frozen at 0.11 s, inside A's step [0.1, 0.12): B goes on reading A's output
    describing 0.1 s (5 steps), not the one A's step in progress ends on."""
    b, _ = _slow_to_fast(exchange, [TimedEvent(Fraction(11, 100), "b.x", "override")])
    seen = dict(b.seen)
    assert seen[0.109] == 5.0
    assert {seen[round(0.11 + k / 1000, 6)] for k in range(100)} == {5.0}
