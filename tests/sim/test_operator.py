"""The simulated operator's hand: where its mocap body is for the hand pose it holds."""

from __future__ import annotations

import numpy as np
import pytest

from sim.config import apply_overrides, load_config
from sim.operator import HAND_HOME
from sim.twin import Twin
from sim.vision.buttons import palm_centre
from sim.vision.skeleton import HandTruth, hand_keypoints, pinch_point


def test_the_hand_holds_the_screw_between_thumb_and_index_then_opens() -> None:
    """Placing a screw, the closed hand's pinch point (thumb and index tips) is the hand's
    reference point, with the hand's body at the wrist that puts it there (also while it holds
    the screw still, where the reference is set, not moved to); let go, the open hand's palm
    centre is. The hand's orientation is fixed (its offsets are computed once)."""
    tw = Twin(apply_overrides(load_config(), {"vision.enabled": False}))
    op, w = tw.operator, tw.world
    op.place_screw(1)
    closed = opened = 0
    held = 0
    for _ in range(6000):
        tw.advance()
        act = op.current
        held += act is not None and getattr(act, "phase", None) == "hold"
        if held == 300:
            op.detection_ack = True  # what a detection of the held screw does
        wrist = w.data.mocap_pos[w.hand_mocap]
        hand = HandTruth(wrist.copy(), op.palm_normal, op.hand_open, op.fingers)
        if op.hand_open == 0.0:
            closed += 1
            np.testing.assert_allclose(pinch_point(hand), op.hand, rtol=0, atol=1e-12)
        elif closed:
            opened += 1
            centre = palm_centre(hand_keypoints(hand))
            np.testing.assert_allclose(centre, op.hand, rtol=0, atol=1e-12)
        if opened > 50:
            break
    assert held >= 300 and closed > held and opened > 50 and w.drive.screws[1].placed
    with pytest.raises(ValueError, match="read-only"):
        op.palm_normal[0] = 1.0


def test_a_hand_at_rest_moves_the_tick_its_target_changes() -> None:
    """At rest on its target the hand (and its mocap body) stays put; given a new target (a
    press of GO) it moves at once, one tick's worth of its speed towards it. The shared home
    target cannot be written (the hand's arrays are replaced, never written in place)."""
    tw = Twin(apply_overrides(load_config(), {"vision.enabled": False}))
    op, w = tw.operator, tw.world
    tw.advance(20)
    body = w.data.mocap_pos[w.hand_mocap].copy()
    hand = op.hand.copy()
    tw.advance(20)
    np.testing.assert_array_equal(w.data.mocap_pos[w.hand_mocap], body)
    np.testing.assert_array_equal(op.hand, hand)
    op.press("GO")
    tw.advance()
    step = float(np.linalg.norm(op.hand - hand))
    assert step == pytest.approx(op.cfg.hand_speed_m_s * tw.dt, rel=1e-9)
    assert float(np.linalg.norm(w.data.mocap_pos[w.hand_mocap] - body)) > 0.5 * step
    with pytest.raises(ValueError, match="read-only"):
        HAND_HOME[0] = 0.0


def test_coupling_feels_the_robot_without_drawing_its_sensor_noise(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Through a whole coupling (push, then holding the robot still: the hand feels its
    velocity) the robot's sensors are sampled once a tick, by the tick itself: the simulated
    human reads the true motion and leaves the noise streams of the sensors alone, so a run's
    sensor noise does not depend on what the operator does."""
    from sim.fsm_types import FsmState, Phase
    from sim.world import World

    tw = Twin(apply_overrides(load_config(), {"vision.enabled": False}))
    op = tw.operator
    tw.advance(200)
    tw.world.place_screw(1)
    tw.register_detection(1, tw.world.screw_frame(1), {"source": "truth"})
    tw.press("GO")
    for _ in range(400):
        tw.advance(50)
        if (tw.fsm.state, tw.fsm.phase) == (FsmState.S1, Phase.COUPLING):
            break
    assert (tw.fsm.state, tw.fsm.phase) == (FsmState.S1, Phase.COUPLING)
    samples = []
    measure = World._measure
    monkeypatch.setattr(World, "_measure", lambda w, s: samples.append(1) or measure(w, s))
    op.couple(1)
    ticks = settled = 0
    while op.busy and ticks < 10_000:
        tw.advance()
        ticks += 1
        settled += getattr(op.current, "phase", None) == "settle"
    assert settled > 100 and not op.busy  # it held the robot still, then let go
    assert len(samples) == ticks
    assert tw.world.drive.screws[1].engaged and op.log.couple_failures == []
