"""sim.screw_results: per-screw results accumulated at every 1 kHz tick, in a real twin.

One inline drive (screw placed and detected at its true pose, GO, the simulated hand couples,
GO); 400 ticks into the stroke a hand slaps the drill sideways for 4 ticks (shorter than one
~16.7 ms published frame). The test records, tick by tick from the twin's own outputs,
‖F_ext^T‖ and ‖LPF(F_ext^T)‖ of the ticks the FSM drove (its state before each tick), and
compares them with what the snapshot reports."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from sim.config import apply_overrides, load_config
from sim.fsm import FsmState, Phase
from sim.screw_results import ScrewResults, ScrewResultsRecord
from sim.twin import Twin

HOLE = 2
SPIKE_AT, SPIKE_TICKS, SPIKE_N = 400, 4, 80.0
FRAME_TICKS = 16  # a 60 Hz publication samples one tick in ~16.7


@dataclass
class Drive:
    twin: Twin
    raw: np.ndarray  # ‖F_ext^T‖ per driving tick [N]
    filtered: np.ndarray  # ‖LPF(F_ext^T)‖ per driving tick [N]
    t0: float  # sim time of the first driving tick [s]
    cam_gained: int
    depth_mm: float
    results: ScrewResultsRecord


def _driving(tw: Twin) -> bool:
    out = tw.fsm_out
    return out.state is FsmState.S2 and out.phase is Phase.DRIVING


@pytest.fixture(scope="module")
def drive() -> Drive:
    tw = Twin(apply_overrides(load_config(), {"vision.enabled": False}))
    tw.advance(200)
    tw.world.place_screw(HOLE)
    tw.register_detection(HOLE, tw.world.screw_frame(HOLE), {"source": "truth"})
    tw.press("GO")
    for _ in range(400):
        tw.advance(50)
        if (tw.fsm.state, tw.fsm.phase) == (FsmState.S1, Phase.COUPLING):
            break
    tw.couple(HOLE)
    for _ in range(400):
        tw.advance(50)
        if not tw.operator.busy:
            break
    tw.press("GO")
    raw: list[float] = []
    filt: list[float] = []
    t0 = None
    cam0 = tw.world.drive.cam_out_count
    for _ in range(30_000):
        was = _driving(tw)
        if raw and not was:
            break
        k = len(raw)
        if was and SPIKE_AT <= k < SPIKE_AT + SPIKE_TICKS:  # a slap on the drill, +x
            tw.world.set_human_wrench("tool", np.array([SPIKE_N, 0.0, 0.0]))
        elif was and k == SPIKE_AT + SPIKE_TICKS:
            tw.world.clear_human_wrench("tool")
        t = tw.world.t
        tw.advance(1)
        if was:
            assert tw.last_output is not None
            t0 = t if t0 is None else t0
            raw.append(float(np.linalg.norm(tw.last_output.F_ext_T[:3])))
            filt.append(float(np.linalg.norm(tw.controller.ft_filtered_tool[:3])))
    assert tw.fault is None and raw and t0 is not None
    depth = tw.world.screw_states()[HOLE].depth_m * 1e3
    snap = tw.snapshot()
    return Drive(tw, np.array(raw), np.array(filt), t0, tw.world.drive.cam_out_count - cam0,
                 depth, snap.screw_results)  # fmt: skip


def test_a_spike_shorter_than_a_frame_is_caught(drive: Drive) -> None:
    [r] = drive.results.screws
    assert r.id == f"screw-{HOLE}" and r.outcome == "seated"
    peak = int(drive.raw.argmax())
    assert SPIKE_AT <= peak <= SPIKE_AT + SPIKE_TICKS + 1  # the slap is the stroke's peak ...
    assert r.peak_force_raw_n == pytest.approx(drive.raw.max(), rel=1e-12)
    rest = np.r_[drive.raw[:SPIKE_AT], drive.raw[SPIKE_AT + SPIKE_TICKS + 2 :]]
    assert r.peak_force_raw_n > rest.max() + 20.0  # well above anything else in the stroke
    # frames a tick before the slap and one frame later would have missed it
    frames = drive.raw[SPIKE_AT - 1 :: FRAME_TICKS]
    assert frames[0] < 0.5 * r.peak_force_raw_n and frames[1] < 0.5 * r.peak_force_raw_n


def test_filtered_is_the_controllers_low_pass_and_below_raw(drive: Drive) -> None:
    [r] = drive.results.screws
    assert drive.results.filter_hz == drive.twin.config.controller.tool_filter_hz
    assert r.peak_force_filtered_n == pytest.approx(drive.filtered.max(), rel=1e-12)
    assert r.peak_force_filtered_n is not None and r.peak_force_raw_n is not None
    assert r.peak_force_filtered_n <= r.peak_force_raw_n
    assert r.peak_force_filtered_n < 0.5 * r.peak_force_raw_n  # 4 ms through 5 Hz: a ripple


def test_time_to_seat_depth_and_cam_outs(drive: Drive) -> None:
    [r] = drive.results.screws
    dt = drive.twin.dt
    assert r.drive_started_s == pytest.approx(drive.t0, abs=1e-9)
    assert r.time_to_seat_s == pytest.approx((len(drive.raw) - 1) * dt, abs=1e-9)
    assert r.depth_mm == pytest.approx(drive.depth_mm, abs=1e-6)
    assert r.cam_outs == drive.cam_gained
    s = drive.results.summary
    assert s.done and (s.placed, s.seated, s.failed) == (1, 1, 0)
    assert s.max_peak_force_raw_n == r.peak_force_raw_n


def test_a_reset_clears_the_results(drive: Drive) -> None:
    tw = drive.twin
    assert tw.snapshot().screw_results.screws  # still there before the reset
    tw.reset()
    res = tw.step(5).screw_results
    assert res.screws == () and not res.summary.done and res.summary.placed == 0


def test_an_interrupted_attempt_and_a_placed_screw() -> None:
    res = ScrewResults()
    f = np.array([3.0, 4.0, 0.0, 9.0, 9.0, 9.0])  # the torques are not a force
    res.start("screw-1", 1, 1.0, cam_outs=5)
    res.tick(f, 0.5 * f, 7)
    assert res.driving == "screw-1"
    res.interrupt(1.5)
    out = res.record([(1, 0.004), (3, 0.0)], 5.0)
    one, three = out.screws
    assert one.outcome == "failed: interrupted" and one.peak_force_raw_n == pytest.approx(5.0)
    assert one.peak_force_filtered_n == pytest.approx(2.5) and one.cam_outs == 2
    assert one.time_to_seat_s is None and one.depth_mm == pytest.approx(4.0)
    assert three.outcome == "placed" and three.peak_force_raw_n is None
    assert not out.summary.done and out.summary.failed == 1 and out.summary.span_s == 0.5
