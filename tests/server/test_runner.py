"""The pacing thread: real-time factor, pause, single-step, speed, reset, commands, faults."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from server.runner import RunnerStopped, SimRunner


@pytest.fixture
def runner(fake_twin: Any) -> Iterator[SimRunner]:
    r = SimRunner(lambda: fake_twin(tick_cost_s=0.0001), publish_hz=60)
    r.start()
    yield r
    r.stop()


def _measure_rtf(r: SimRunner, seconds: float) -> float:
    f0, w0 = r.latest, time.perf_counter()
    time.sleep(seconds)
    f1, w1 = r.latest, time.perf_counter()
    assert f0 is not None and f1 is not None
    return (f1.sim_time_s - f0.sim_time_s) / (w1 - w0)


def test_real_time_factor_is_one(runner: SimRunner) -> None:
    time.sleep(0.2)
    rtf = _measure_rtf(runner, 2.0)
    assert rtf == pytest.approx(1.0, abs=0.03)
    assert runner.status()["rtf"] == pytest.approx(1.0, abs=0.03)


def test_publishes_at_the_telemetry_rate(runner: SimRunner) -> None:
    seen: list[float] = []
    unsubscribe = runner.subscribe(lambda f: seen.append(time.perf_counter()))
    time.sleep(1.0)
    unsubscribe()
    assert 50 <= len(seen) <= 70
    n = len(seen)
    time.sleep(0.1)
    assert len(seen) == n  # unsubscribed


def test_pause_resume_and_single_step(runner: SimRunner) -> None:
    runner.pause().result(2)
    t0 = runner.latest.sim_time_s  # type: ignore[union-attr]
    time.sleep(0.2)
    assert runner.latest.sim_time_s == t0  # type: ignore[union-attr]
    assert runner.status()["paused"] is True
    runner.step(1).result(2)
    assert runner.latest.sim_time_s == pytest.approx(t0 + 0.001)  # type: ignore[union-attr]
    runner.step(250).result(5)
    assert runner.latest.sim_time_s == pytest.approx(t0 + 0.251)  # type: ignore[union-attr]
    runner.resume().result(2)
    time.sleep(0.3)
    assert runner.latest.sim_time_s > t0 + 0.4  # type: ignore[union-attr]


def test_speed_factors(runner: SimRunner) -> None:
    runner.set_speed(0.5).result(2)
    assert _measure_rtf(runner, 1.0) == pytest.approx(0.5, abs=0.03)
    runner.set_speed(math.inf).result(2)
    assert _measure_rtf(runner, 0.5) > 2.0  # 0.1 ms/tick fake: several × real time
    assert runner.status()["speed"] is None
    runner.set_speed(1.0).result(2)
    with pytest.raises(ValueError):
        runner.set_speed(0.0)


def test_reset_starts_a_new_generation(runner: SimRunner) -> None:
    time.sleep(0.1)
    runner.reset(seed=3).result(5)
    frame = runner.latest
    assert frame is not None and frame.generation == 1
    assert frame.sim_time_s < 0.05


def test_commands_run_in_the_sim_thread_with_results_and_errors(
    runner: SimRunner, command_error: Any
) -> None:
    names = runner.call_sync(lambda twin: threading.current_thread().name)
    assert names == "cotwin-sim"
    assert runner.call_sync(lambda twin: twin.press("GO")) == "S1"
    with pytest.raises(command_error, match="unknown button"):
        runner.call_sync(lambda twin: twin.press("JUMP"))


def test_twin_exception_stops_stepping_but_keeps_serving(fake_twin: Any) -> None:
    class Broken(fake_twin):  # type: ignore[misc, valid-type]
        def step(self, n: int = 1):  # type: ignore[no-untyped-def]
            if self.ticks > 50:
                raise FloatingPointError("NaN in qacc")
            return super().step(n)

    r = SimRunner(lambda: Broken())
    r.start()
    try:
        time.sleep(0.3)
        st = r.status()
        assert st["running"] and "NaN" in (st["error"] or "")
        assert r.call_sync(lambda twin: 42) == 42  # still answers commands
        r.reset().result(2)
        assert r.status()["error"] is None
    finally:
        r.stop()


def test_a_broken_subscriber_does_not_stop_the_cell(runner: SimRunner) -> None:
    def boom(_frame: object) -> None:
        raise RuntimeError("subscriber bug")

    runner.subscribe(boom)
    t0 = runner.latest.sim_time_s  # type: ignore[union-attr]
    time.sleep(0.2)
    assert runner.latest.sim_time_s > t0 + 0.1  # type: ignore[union-attr]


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


def test_lag_is_dropped_not_raced(fake_twin: Any) -> None:
    """A tick slower than real time: the runner counts overruns and stays responsive."""
    r = SimRunner(lambda: fake_twin(tick_cost_s=0.0015), max_lag_s=0.05)
    r.start()
    try:
        time.sleep(0.5)
        st = r.status()
        assert st["overruns"] >= 1
        assert r.call_sync(lambda twin: "ok", timeout=1.0) == "ok"
    finally:
        r.stop()
