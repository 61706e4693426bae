"""The pacing thread: real-time factor, pause, single-step, speed, reset, commands, faults.

The pacing tests run the runner on a :class:`VirtualClock` (it stands in for the ``time``
module inside ``server.runner``): that clock moves only when the runner sleeps or a twin's step
charges its cost, so the real-time factor, the publication rate and the lag handling are
checked exactly, however loaded the machine is. The other tests use the real clock and wait for
what they need with generous deadlines; none asserts how fast anything happened."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

import server.runner
from server.runner import Frame, RunnerStopped, SimRunner

WAIT_S = 60.0  # generous deadline for a condition (never an assertion on speed)


def _until(cond: Callable[[], Any], what: str, timeout: float = WAIT_S) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        out = cond()
        if out:
            return out
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


class VirtualClock:
    """``time`` for ``server.runner``: ``perf_counter`` is a virtual clock that advances by what
    the runner sleeps (each sleep also really sleeps, so the thread idles as it would), by what
    a twin charges with :meth:`charge`, and by 0.1 µs per reading (so that a loop that only
    reads the clock still sees it move); the real time a loaded machine adds is not seen."""

    READ_COST_S = 1e-7

    def __init__(self) -> None:
        self.t = 1000.0

    def perf_counter(self) -> float:
        self.t += self.READ_COST_S
        return self.t

    monotonic = perf_counter

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.t += seconds
            time.sleep(seconds)

    def charge(self, seconds: float) -> None:
        self.t += seconds

    @staticmethod
    def time() -> float:
        return time.time()


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> VirtualClock:
    c = VirtualClock()
    monkeypatch.setattr(server.runner, "time", c)
    return c


def _charged_twin(fake_twin: Any, clock: VirtualClock, tick_cost_s: float) -> Callable[[], Any]:
    """A FakeTwin whose every tick costs ``tick_cost_s`` of virtual time."""

    class Charged(fake_twin):  # type: ignore[misc, valid-type]
        def step(self, n: int = 1):  # type: ignore[no-untyped-def]
            clock.charge(n * tick_cost_s)
            return super().step(n)

    return Charged


class Recorder:
    """Subscribed to a runner: every frame with the virtual time of its publication."""

    def __init__(self, runner: SimRunner, clock: VirtualClock) -> None:
        self.clock = clock
        self.frames: list[tuple[float, Frame]] = []
        self._lock = threading.Lock()
        self.unsubscribe = runner.subscribe(self._on)

    def _on(self, frame: Frame) -> None:
        with self._lock:
            self.frames.append((self.clock.t, frame))

    def window(self, seconds: float) -> list[tuple[float, Frame]]:
        """The frames of the next ``seconds`` of virtual time (waits for them)."""
        t0 = self.clock.t
        _until(lambda: self.clock.t > t0 + seconds, f"{seconds} s of virtual time")
        with self._lock:
            return [(t, f) for t, f in self.frames if t0 <= t < t0 + seconds]


def _rtf(frames: list[tuple[float, Frame]]) -> float:
    (ta, fa), (tb, fb) = frames[0], frames[-1]
    return (fb.sim_time_s - fa.sim_time_s) / (tb - ta)


@pytest.fixture
def vrunner(fake_twin: Any, clock: VirtualClock) -> Iterator[SimRunner]:
    """A runner on the virtual clock; each tick costs 0.1 ms (a tenth of real time)."""
    r = SimRunner(_charged_twin(fake_twin, clock, 0.0001), publish_hz=60)
    r.start()
    yield r
    r.stop()


@pytest.fixture
def runner(fake_twin: Any) -> Iterator[SimRunner]:
    r = SimRunner(lambda: fake_twin(tick_cost_s=0.0001), publish_hz=60)
    r.start()
    yield r
    r.stop()


def test_real_time_factor_is_one(vrunner: SimRunner, clock: VirtualClock) -> None:
    rec = Recorder(vrunner, clock)
    rec.window(0.2)  # settle
    frames = rec.window(2.0)
    assert _rtf(frames) == pytest.approx(1.0, abs=0.01)
    assert vrunner.status()["rtf"] == pytest.approx(1.0, abs=0.01)


def test_publishes_at_the_telemetry_rate(vrunner: SimRunner, clock: VirtualClock) -> None:
    rec = Recorder(vrunner, clock)
    rec.window(0.2)
    frames = rec.window(1.0)
    assert 59 <= len(frames) <= 61  # 60 Hz of (virtual) wall time
    seqs = [f.seq for _t, f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # every frame, in order
    rec.unsubscribe()
    n = len(rec.frames)
    rec.window(0.2)
    assert len(rec.frames) == n  # unsubscribed


def test_pause_resume_and_single_step(runner: SimRunner) -> None:
    runner.pause().result(WAIT_S)
    t0 = runner.latest.sim_time_s  # type: ignore[union-attr]
    time.sleep(0.2)
    assert runner.latest.sim_time_s == t0  # type: ignore[union-attr]
    assert runner.status()["paused"] is True
    runner.step(1).result(WAIT_S)
    assert runner.latest.sim_time_s == pytest.approx(t0 + 0.001)  # type: ignore[union-attr]
    runner.step(250).result(WAIT_S)
    assert runner.latest.sim_time_s == pytest.approx(t0 + 0.251)  # type: ignore[union-attr]
    runner.resume().result(WAIT_S)
    _until(lambda: runner.latest.sim_time_s > t0 + 0.4, "the clock to run again")  # type: ignore[union-attr]
    assert runner.status()["paused"] is False


def test_speed_factors(vrunner: SimRunner, clock: VirtualClock) -> None:
    rec = Recorder(vrunner, clock)
    vrunner.set_speed(0.5).result(WAIT_S)
    rec.window(0.2)
    assert _rtf(rec.window(1.0)) == pytest.approx(0.5, abs=0.01)
    vrunner.set_speed(math.inf).result(WAIT_S)
    rec.window(0.2)
    # As fast as the ticks' cost allows: 1 ms of sim per 0.1 ms tick, no sleeping.
    assert _rtf(rec.window(0.5)) == pytest.approx(10.0, rel=0.02)
    assert vrunner.status()["speed"] is None
    vrunner.set_speed(1.0).result(WAIT_S)
    rec.window(0.2)
    assert _rtf(rec.window(1.0)) == pytest.approx(1.0, abs=0.01)
    assert vrunner.status()["speed"] == 1.0
    with pytest.raises(ValueError):
        vrunner.set_speed(0.0)


def test_reset_starts_a_new_generation(runner: SimRunner) -> None:
    frames: list[Frame] = []
    runner.subscribe(frames.append)
    _until(lambda: runner.latest.sim_time_s > 0.05, "the clock to run")  # type: ignore[union-attr]
    runner.reset(seed=3).result(WAIT_S)
    frame = runner.latest
    assert frame is not None and frame.generation == 1
    first = next(f for f in frames if f.generation == 1)
    assert first.sim_time_s == 0.0  # the new generation starts from zero
    assert all(f.generation == 0 for f in frames[: frames.index(first)])


def test_commands_run_in_the_sim_thread_with_results_and_errors(
    runner: SimRunner, command_error: Any
) -> None:
    names = runner.call_sync(lambda twin: threading.current_thread().name, timeout=WAIT_S)
    assert names == "cotwin-sim"
    assert runner.call_sync(lambda twin: twin.press("GO"), timeout=WAIT_S) == "S1"
    with pytest.raises(command_error, match="unknown button"):
        runner.call_sync(lambda twin: twin.press("JUMP"), timeout=WAIT_S)


def test_twin_exception_stops_stepping_but_keeps_serving(fake_twin: Any) -> None:
    class Broken(fake_twin):  # type: ignore[misc, valid-type]
        def step(self, n: int = 1):  # type: ignore[no-untyped-def]
            if self.ticks > 50:
                raise FloatingPointError("NaN in qacc")
            return super().step(n)

    r = SimRunner(lambda: Broken())
    r.start()
    try:
        st = _until(lambda: (s := r.status())["error"] and s, "the twin's error")
        assert st["running"] and "NaN" in st["error"]
        ticks = st["ticks"]
        time.sleep(0.2)
        assert r.status()["ticks"] == ticks  # stepping stopped
        assert r.call_sync(lambda twin: 42, timeout=WAIT_S) == 42  # still answers commands
        r.reset().result(WAIT_S)
        assert r.status()["error"] is None
    finally:
        r.stop()


def test_a_broken_subscriber_does_not_stop_the_cell(runner: SimRunner) -> None:
    def boom(_frame: object) -> None:
        raise RuntimeError("subscriber bug")

    runner.subscribe(boom)
    seen: list[Frame] = []
    runner.subscribe(seen.append)  # called after the broken one
    t0 = runner.latest.sim_time_s  # type: ignore[union-attr]
    _until(lambda: runner.latest.sim_time_s > t0 + 0.1, "the clock to run on")  # type: ignore[union-attr]
    assert seen, "the subscriber after the broken one got no frame"


def test_stopped_runner_refuses_commands(fake_twin: Any) -> None:
    r = SimRunner(lambda: fake_twin())
    fut = r.submit(lambda twin: 1)
    with pytest.raises(RunnerStopped):
        fut.result(1)
    r.start()
    r.stop()
    with pytest.raises(RunnerStopped):
        r.call_sync(lambda twin: 1)


def test_factory_failure_is_reported() -> None:
    def bad() -> Any:
        raise RuntimeError("no model")

    with pytest.raises(RuntimeError, match="no model"):
        SimRunner(bad).start()


def test_lag_is_dropped_not_raced(fake_twin: Any, clock: VirtualClock) -> None:
    """A tick slower than real time (1.5 ms per 1 ms tick): the runner drops the lag (counted
    in ``overruns``), steps as fast as the ticks allow, and stays responsive."""
    r = SimRunner(_charged_twin(fake_twin, clock, 0.0015), max_lag_s=0.05)
    r.start()
    try:
        rec = Recorder(r, clock)
        rec.window(0.5)
        assert r.status()["overruns"] >= 1
        overruns = r.status()["overruns"]
        assert _rtf(rec.window(1.0)) == pytest.approx(1 / 1.5, rel=0.02)
        assert r.status()["overruns"] > overruns  # it keeps dropping the lag, not racing
        assert r.call_sync(lambda twin: "ok", timeout=WAIT_S) == "ok"
    finally:
        r.stop()
