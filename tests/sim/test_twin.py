"""sim.twin: commands, snapshots, the safe stop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.config import apply_overrides, load_config
from sim.errors import ConflictError
from sim.so3 import pose7
from sim.twin import RESET_CAUSE, CommandError, Twin


@pytest.fixture()
def twin() -> Twin:
    return Twin(apply_overrides(load_config(), {"vision.enabled": False}))


def test_snapshot_is_json_and_has_the_contract_keys(twin: Twin) -> None:
    snap = twin.step(10).to_dict()
    text = json.dumps(snap)
    assert json.loads(text)["fsm_state"] == "IDLE"
    for key in ("sim_time_s", "fsm_state", "screws", "F_ext_T", "F_ext_E", "F_H", "E", "x",
                "x_c", "drill", "vision", "events", "fault"):  # fmt: skip
        assert key in snap
    assert snap["sim_time_s"] == pytest.approx(0.010, abs=1e-9)


def test_taking_snapshots_does_not_change_the_run() -> None:
    """A snapshot reads the twin, never its sensors: the live server takes one per published
    frame, a scripted run none, and the same seed must give the same run. The observer's
    F_ext^E carries the joint-torque sensors' noise, so a snapshot that drew a sample would
    shift every later reading."""
    cfg = apply_overrides(load_config(), {"vision.enabled": False})
    watched, alone = Twin(cfg, seed=3), Twin(cfg, seed=3)
    assert watched.world.config.torque_sensor_noise_nm > 0  # the noise the reads would draw
    for _ in range(60):
        watched.advance(5)
        watched.snapshot()  # a frame published every 5 ticks
        alone.advance(5)
    assert watched.last_output is not None and alone.last_output is not None
    np.testing.assert_array_equal(watched.last_output.F_ext_E, alone.last_output.F_ext_E)
    np.testing.assert_array_equal(watched.world.data.qpos, alone.world.data.qpos)
    snap, measured = watched.snapshot(), watched.world.robot_state()  # the same values
    assert snap.robot.q == tuple(float(v) for v in measured.q)
    assert snap.robot.x == pose7(measured.X_C)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda tw: tw.press("MAYBE"), "button"),
        (lambda tw: tw.place_screw(hole=17), "hole"),
        (lambda tw: tw.place_screw(xy=(2.0, 2.0)), "xy"),
        (lambda tw: tw.push("elbow", [1, 0, 0], None, 1.0), "point"),
        (lambda tw: tw.push("tool", [1e4, 0, 0], None, 1.0), "force"),
        (lambda tw: tw.push("tool", [1, 0, 0], None, 0.0), "duration_s"),
    ],
)
def test_bad_commands_say_which_field(twin: Twin, call, field: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(CommandError) as exc:
        call(twin)
    assert exc.value.field == field


def test_a_second_screw_in_the_same_hole_is_a_conflict(twin: Twin) -> None:
    twin.place_screw(hole=2)
    with pytest.raises(CommandError) as exc:
        twin.place_screw(hole=2)
    assert isinstance(exc.value, ConflictError)


@pytest.mark.parametrize("where", ["arm", "drill"])
def test_divergence_stops_the_robot_safely_and_is_reported(twin: Twin, where: str) -> None:
    """NaN in the arm's velocities, or in a dof the arm's reflexes do not read (the drill's
    rotor): the whole state is checked, the physics is reported as diverged."""
    twin.advance(150)
    q_before = twin.world.robot_state().q.copy()
    w = twin.world
    dofs = w.vs if where == "arm" else w.drive.motor.rotor_v
    w.data.qvel[dofs] = np.nan  # the physics blows up
    twin.advance(200)
    snap = twin.snapshot()
    assert snap.fault is not None and snap.fault.cause == "non_finite"
    assert snap.fault.message == "physics diverged (non-finite state)"
    assert snap.fsm.state == "FAULT"
    assert [e.kind for e in snap.events].count("fault") == 1  # recorded once, not per tick
    assert twin.world.is_finite()
    assert not snap.drill.on
    twin.advance(500)  # it keeps running, holding still near where it was
    assert np.abs(twin.world.robot_state().q - q_before).max() < 0.05


def test_gains_change_live_and_are_validated(twin: Twin) -> None:
    cfg = twin.set_gains({"impedance.K_trans": 800.0, "kf_z": 0.002})
    assert cfg["impedance"]["K_trans"] == 800.0
    assert twin.config.planner.kf_S[2] == 0.002
    with pytest.raises(ValueError):
        twin.set_gains({"impedance.K_trans": -1.0})
    assert twin.config.controller.impedance.K_trans == 800.0  # nothing lost on a bad change


def test_a_reset_says_which_presses_it_dropped(twin: Twin) -> None:
    """GO and REST pressed but not decided (no tick yet) when the twin is reset: the new cell's
    first events are one ``ignored`` event per press, with its cmd_id and the reset as cause;
    the new FSM never sees them."""
    twin.press("GO", source="gui", cmd_id="go-1")
    twin.press("REST")
    twin.reset()
    dropped = [(e.kind, e.seq, e.data) for e in twin.events]
    assert dropped == [
        ("ignored", 1, {"cmd_id": "go-1", "cause": RESET_CAUSE, "button": "GO"}),
        ("ignored", 2, {"cause": RESET_CAUSE, "button": "REST"}),
    ]
    twin.step(5)
    assert [e.seq for e in twin.events] == [1, 2]  # nothing left for the new FSM to decide
    assert twin.snapshot().fsm.state == "IDLE"
