"""Virtual buttons: coloured markers found in the ray-cast colour image; dwell/press/re-arm."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim.vision.buttons import (
    BUTTON_GO,
    BUTTON_REST,
    ButtonConfig,
    ButtonEvent,
    Marker,
    MarkerColour,
    MarkerConfig,
    MarkerDetector,
    VirtualButtons,
    palm_centre,
)
from sim.vision.camera import CameraConfig, DepthCamera
from sim.vision.skeleton import HandTruth, hand_keypoints

TILT = 12.0  # deg, table tilted about world x


def _scene(markers: bool = True) -> tuple[mujoco.MjModel, mujoco.MjData]:
    pads = (
        """<geom name="button_go" type="box" size="0.025 0.025 0.0005" pos="-0.1 -0.05 0.0005"
                 rgba="0.1 0.75 0.15 1"/>
           <geom name="button_rest" type="box" size="0.025 0.025 0.0005" pos="0.1 -0.05 0.0005"
                 rgba="0.85 0.08 0.1 1"/>"""
        if markers
        else ""
    )
    xml = f"""<mujoco><worldbody>
      <geom type="plane" size="3 3 0.1" rgba=".5 .5 .5 1"/>
      <body name="table" pos="0 0 0.75" euler="{TILT} 0 0">
        <geom name="top" type="box" size="0.4 0.3 0.01" pos="0 0 -0.01" rgba=".62 .45 .28 1"/>
        <geom name="bolt" type="cylinder" size="0.005 0.01" pos="0 0.05 0.01" rgba=".2 .2 .2 1"/>
        {pads}
      </body>
      <camera name="d435i" pos="0 -0.55 1.45" xyaxes="1 0 0 0 0.766 0.643"/>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _pad_top(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> tuple[np.ndarray, ...]:
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    R = data.geom_xmat[g].reshape(3, 3)
    return data.geom_xpos[g] + R[:, 2] * 0.0005, R[:, 2]


@pytest.mark.parametrize("config", [CameraConfig(), CameraConfig(width=848, height=480, seed=2)])
def test_markers_found_at_their_positions(config: CameraConfig) -> None:
    model, data = _scene()
    det = MarkerDetector()
    found = det.locate(DepthCamera(model, "d435i", config), data)
    assert set(found) == {BUTTON_GO, BUTTON_REST} and det.markers == found
    for name, geom in ((BUTTON_GO, "button_go"), (BUTTON_REST, "button_rest")):
        p, n = _pad_top(model, data, geom)
        m = found[name]
        assert np.linalg.norm(m.position - p) < 0.005  # well inside a 4 cm button
        assert np.degrees(np.arccos(m.normal @ n)) < 3.0
        assert m.area_px > 20 and m.n_points > 10
        u, v = m.pixel
        assert 0 <= u < config.width and 0 <= v < config.height
    # GO is on the left of the image, REST on the right (world x = image right)
    assert found[BUTTON_GO].pixel[0] < found[BUTTON_REST].pixel[0]


def test_no_markers_no_detection_and_wood_is_not_red() -> None:
    model, data = _scene(markers=False)
    frame = DepthCamera(model, "d435i").capture(data)
    assert MarkerDetector().detect(frame) == {}
    # a custom colour table: the table top's brown is found when asked for
    brown = MarkerColour(name="WOOD", hsv=(((8, 80, 40), (25, 255, 255)),))
    found = MarkerDetector(MarkerConfig(markers=(brown,))).detect(frame)
    assert "WOOD" in found
    with pytest.raises(ValueError):
        MarkerColour(name="bad", hsv=(((10, 0, 0), (5, 255, 255)),))


# -- dwell to press -----------------------------------------------------------------------------

N_UP = np.array([0.0, -np.sin(np.radians(TILT)), np.cos(np.radians(TILT))])
GO = Marker(BUTTON_GO, np.array([-0.1, -0.05, 0.74]), N_UP)
REST = Marker(BUTTON_REST, np.array([0.1, -0.05, 0.74]), N_UP)


def _flat_hand(palm_at: np.ndarray) -> np.ndarray:
    """A flat right hand lying on the table, palm centre at ``palm_at``."""
    h = HandTruth(np.zeros(3), -N_UP, 1.0, np.array([0.0, 1.0, 0.0]))
    kp = hand_keypoints(h)
    return kp - palm_centre(kp) + palm_at


def _feed(btn: VirtualButtons, t0: float, t1: float, hands, fps: float = 15.0):
    events: list[ButtonEvent] = []
    for k in range(round((t1 - t0) * fps)):
        t = t0 + k / fps
        events += btn.update(t, hands(t) if callable(hands) else hands)
    return events


def test_dwell_presses_once_and_rearms_after_leaving() -> None:
    btn = VirtualButtons({BUTTON_GO: GO, BUTTON_REST: REST})
    on_go = _flat_hand(GO.position + 0.02 * N_UP)
    ev = _feed(btn, 0.0, 3.0, on_go)
    pressed = [e for e in ev if e.kind == "pressed"]
    assert len(pressed) == 1 and pressed[0].button == BUTTON_GO
    assert pressed[0].t == pytest.approx(1.0, abs=1 / 15 + 1e-9)
    progress = [e.progress for e in ev if e.kind == "pressing"]
    assert progress[0] == 0.0 and np.all(np.diff(progress) > 0) and progress[-1] < 1.0
    assert all(e.button == BUTTON_GO for e in ev)  # REST never sees the hand
    # leave → released (armed again) → a second press
    ev = _feed(btn, 3.0, 4.0, None)
    assert [e.kind for e in ev] == ["released"]
    ev = _feed(btn, 4.0, 5.5, [on_go])
    assert [e.kind for e in ev].count("pressed") == 1


def test_moving_far_or_high_hands_do_not_press() -> None:
    btn = VirtualButtons({BUTTON_GO: GO}, ButtonConfig(dwell_time=1.0))
    # sliding across the marker at 5 cm/s: the dwell keeps restarting
    slide = _feed(
        btn, 0, 1.6, lambda t: _flat_hand(GO.position + np.array([-0.04 + 0.05 * t, 0, 0.02]))
    )
    assert not any(e.kind == "pressed" for e in slide)
    assert max(e.progress for e in slide) < 0.7
    assert _feed(btn, 2, 4, _flat_hand(GO.position + np.array([0.06, 0, 0.02]))) == []  # beside it
    assert _feed(btn, 4, 6, _flat_hand(GO.position + 0.2 * N_UP)) == []  # hovering high
    # resting again presses
    assert any(e.kind == "pressed" for e in _feed(btn, 6, 8, _flat_hand(GO.position)))


def test_short_tracking_gaps_and_noisy_keypoints_still_press() -> None:
    rng = np.random.default_rng(0)
    btn = VirtualButtons({BUTTON_GO: GO, BUTTON_REST: REST})
    base = _flat_hand(REST.position + 0.02 * N_UP)

    def noisy(t: float):
        if 0.4 < t < 0.6:  # the tracker loses the hand for 0.2 s
            return None
        return [base + 0.008 * rng.standard_normal(base.shape)]

    ev = _feed(btn, 0, 2, noisy)
    pressed = [e for e in ev if e.kind == "pressed"]
    assert len(pressed) == 1 and pressed[0].button == BUTTON_REST
    assert pressed[0].t == pytest.approx(1.0, abs=0.07)


def test_two_hands_two_buttons() -> None:
    btn = VirtualButtons({BUTTON_GO: GO, BUTTON_REST: REST})
    hands = [_flat_hand(GO.position), _flat_hand(REST.position)]
    ev = _feed(btn, 0, 1.5, hands)
    assert sorted(e.button for e in ev if e.kind == "pressed") == [BUTTON_GO, BUTTON_REST]
