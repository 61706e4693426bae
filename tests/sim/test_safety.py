"""sim.safety and the twin's reflexes: each reflex injected, the latch, recover, reset."""

from __future__ import annotations

import numpy as np
import pytest

from sim.config import apply_overrides, load_config
from sim.safety import (
    NO_CONTACT,
    PANDA_DQ_MAX,
    CellContact,
    ReflexConfig,
    ReflexMonitor,
    joint_limit_torque,
)
from sim.scenarios import abuse
from sim.twin import CommandError, Twin
from sim.world import TAU_MAX

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
Q_OK = np.array([0.0, -0.25, 0.0, -2.25, 0.0, 2.0, 0.785])


MINI45_RANGE = np.array([290.0, 290.0, 580.0, 10.0, 10.0, 10.0])  # SI-290-10


def monitor(**cfg: object) -> ReflexMonitor:
    return ReflexMonitor(ReflexConfig(**cfg), Q_MIN, Q_MAX, TAU_MAX, MINI45_RANGE, 0.001)  # type: ignore[arg-type]


def check(m: ReflexMonitor, **kw: object):  # type: ignore[no-untyped-def]
    args: dict[str, object] = {
        "t": 1.0,
        "q": Q_OK,
        "dq": np.zeros(7),
        "tau_cmd": np.zeros(7),
        "v_C": 0.0,
        "v_E": 0.0,
        "ft_saturated": False,
        "ft": np.zeros(6),
        "contact": NO_CONTACT,
    }
    args.update(kw)
    return m.check(**args)  # type: ignore[arg-type]


# --- the monitor, one reflex at a time -----------------------------------------------------------


def test_nothing_trips_at_rest() -> None:
    assert check(monitor()) is None


def test_joint_position_limit_trips_just_past_the_models_range() -> None:
    m = monitor()
    q = Q_OK.copy()
    q[3] = Q_MAX[3] - 1e-4
    assert check(m, q=q) is None
    q[3] = Q_MAX[3] + 1e-4
    r = check(m, q=q)
    assert r is not None and r.cause == "joint_position_limit" and r.values["joint"] == 4


def test_recover_past_a_limit_tolerates_only_moving_back() -> None:
    m = monitor()
    q = Q_OK.copy()
    q[3] = Q_MAX[3] + 0.01
    m.reset(q)  # recovered there
    assert check(m, q=q) is None
    q[3] = Q_MAX[3] + 0.02  # further out: trips again
    assert check(m, q=q) is not None


@pytest.mark.parametrize("j", range(7))
def test_joint_velocity_limit_per_joint(j: int) -> None:
    m = monitor()
    dq = np.zeros(7)
    dq[j] = 0.99 * PANDA_DQ_MAX[j]
    assert check(m, dq=dq) is None
    dq[j] = -1.01 * PANDA_DQ_MAX[j]
    r = check(m, dq=dq)
    assert r is not None and r.cause == "joint_velocity_limit" and r.values["joint"] == j + 1


def test_cartesian_speed_of_tip_and_flange() -> None:
    m = monitor()
    assert check(m, v_C=1.69, v_E=1.69) is None
    r = check(m, v_C=1.71)
    assert r is not None and r.cause == "cartesian_speed" and r.values["frame"] == "X_C"
    r = check(m, v_E=1.71)
    assert r is not None and r.values["frame"] == "X_E"


def test_torque_at_its_limit_trips_only_when_held_long_enough() -> None:
    m = monitor(tau_saturated_s=0.05)  # 50 ticks
    tau = np.zeros(7)
    tau[4] = -12.0
    for _ in range(49):
        assert check(m, tau_cmd=tau) is None
    r = check(m, tau_cmd=tau)
    assert r is not None and r.cause == "torque_limit" and r.values["joint"] == 5
    m.reset()
    for _ in range(49):
        check(m, tau_cmd=tau)
    assert check(m, tau_cmd=np.zeros(7)) is None  # released in time: the timer restarts
    assert check(m, tau_cmd=tau) is None


def test_collision_with_the_cell_over_the_threshold() -> None:
    m = monitor(collision_force_n=60.0)
    assert check(m, contact=CellContact(59.0, "bit_tip", "table", 0.0)) is None
    r = check(m, contact=CellContact(61.0, "link6_c", "plate_g", 0.0))
    assert r is not None and r.cause == "collision" and r.values["cell_geom"] == "plate_g"


def test_ft_at_its_range_trips() -> None:
    m = monitor()
    assert check(m, ft=MINI45_RANGE * 0.99) is None
    ft = np.array([100.0, -290.0, 20.0, 1.0, -2.0, 0.5])  # Fy held at the range
    r = check(m, ft=ft)
    assert r is not None and r.cause == "ft_range" and r.values["axis"] == "Fy"
    r = check(monitor(), ft=np.zeros(6), ft_saturated=True)  # the sensor's own status bit
    assert r is not None and r.cause == "ft_range"


def test_non_finite_state_trips_first() -> None:
    dq = np.zeros(7)
    dq[2] = np.nan
    r = check(monitor(), dq=dq, v_C=5.0)
    assert r is not None and r.cause == "non_finite"


def test_disabled_monitor_trips_nothing() -> None:
    assert check(monitor(enabled=False), v_C=10.0) is None


def test_soft_joint_limit_pushes_away_only_inside_the_margin() -> None:
    cfg = ReflexConfig(q_soft_margin_rad=0.1, K_limit=40.0, D_limit=0.0)
    assert joint_limit_torque(Q_OK, np.zeros(7), Q_MIN, Q_MAX, cfg) is None
    q = Q_OK.copy()
    q[3] = Q_MAX[3] - 0.05  # 0.05 rad into the upper zone
    q[0] = Q_MIN[0] + 0.02  # 0.08 rad into the lower zone
    tau = joint_limit_torque(q, np.zeros(7), Q_MIN, Q_MAX, cfg)
    assert tau is not None
    assert tau[3] == pytest.approx(-40.0 * 0.05) and tau[0] == pytest.approx(40.0 * 0.08)
    assert np.count_nonzero(tau) == 2


def _guard(m: ReflexMonitor, q: np.ndarray, tau: np.ndarray, N: np.ndarray, **kw: object):  # type: ignore[no-untyped-def]
    J_E = np.zeros((6, 7))
    J_E[0, 0] = 1.0  # X_E moves at q̇_1 along x
    args: dict[str, object] = {
        "t": 1.0, "q": q, "dq": np.zeros(7), "tau": tau, "N": N, "J_E": J_E,
        "v_C": np.zeros(6), "ft": np.zeros(6), "ft_saturated": False, "contact": NO_CONTACT,
    }  # fmt: skip
    args.update(kw)
    tau_cmd = np.full(7, np.nan)
    return m.guard(tau_cmd=tau_cmd, **args), tau_cmd  # type: ignore[arg-type]


def test_guard_projects_the_soft_limit_clips_and_checks() -> None:
    m = monitor(q_soft_margin_rad=0.1, K_limit=40.0, D_limit=0.0)
    tau = np.array([100.0, 1.0, 0.0, 0.0, 0.0, 0.0, -30.0])
    before = tau.copy()
    # outside every soft zone: the torque clipped to the Panda's limits (87 / 12 N·m), nothing added
    r, tau_cmd = _guard(m, Q_OK, tau, np.eye(7))
    assert r is None and tau_cmd.tolist() == [87.0, 1.0, 0.0, 0.0, 0.0, 0.0, -12.0]
    # joint 4 0.05 rad into its upper zone: -2 N·m there, through N (here half of it)
    q = Q_OK.copy()
    q[3] = Q_MAX[3] - 0.05
    r, tau_cmd = _guard(m, q, tau, 0.5 * np.eye(7))
    assert r is None
    np.testing.assert_allclose(tau_cmd, [87.0, 1.0, 0.0, -1.0, 0.0, 0.0, -12.0], atol=1e-12)
    assert (tau == before).all()  # the controller's torque is not written
    # the flange's speed from J_E q̇: 1.8 m/s trips the Cartesian reflex, with its value
    dq = np.zeros(7)
    dq[0] = 1.8
    r, _ = _guard(m, Q_OK, np.zeros(7), np.eye(7), dq=dq)
    assert r is not None and r.cause == "cartesian_speed" and r.values["frame"] == "X_E"
    assert r.values["speed_m_s"] == pytest.approx(1.8)
    # disabled: still clipped, nothing trips
    r, tau_cmd = _guard(monitor(enabled=False), Q_OK, tau, np.eye(7), dq=dq)
    assert r is None and tau_cmd[0] == 87.0


def test_config_refuses_speeds_above_the_datasheet() -> None:
    with pytest.raises(ValueError, match="dq_max"):
        ReflexConfig(dq_max=(3.0,) * 7)
    with pytest.raises(ValueError):
        ReflexConfig(v_C_max=2.0)


# --- the twin: injected reflexes, the latch, recover and reset ------------------------------------


@pytest.fixture()
def twin() -> Twin:
    return Twin(apply_overrides(load_config(), {"vision.enabled": False}))


def test_a_joint_velocity_injected_trips_latches_and_brakes(twin: Twin) -> None:
    twin.advance(100)
    twin.world.data.qvel[twin.world.vs.start] = 2.5  # joint 1 over 2.175 rad/s
    twin.advance(1)
    assert twin.fault is not None and twin.fault.cause == "joint_velocity_limit"
    snap = twin.step(1000)
    assert snap.fsm.state == "FAULT" and snap.fault is not None
    assert snap.fault.cause == "joint_velocity_limit" and snap.fault.values["joint"] == 1
    assert not snap.drill.on
    # braked: it came to rest and stays there
    q1 = twin.world.robot_state().q.copy()
    twin.advance(500)
    assert np.abs(twin.world.robot_state().q - q1).max() < 1e-3
    assert np.abs(twin.world.data.qvel[twin.world.vs]).max() < 1e-2
    assert [e.kind for e in twin.events].count("fault") == 1


def test_a_joint_past_its_limit_trips(twin: Twin) -> None:
    w = twin.world
    w.data.qpos[w.qs.start + 3] = w.q_max[3] + 0.002  # joint 4 past -0.0698 rad
    twin.advance(1)
    assert twin.fault is not None and twin.fault.cause == "joint_position_limit"


def test_latched_commands_are_refused_until_recover(twin: Twin) -> None:
    twin.estop("test")
    twin.advance(10)
    assert twin.fault is not None and twin.fault.cause == "estop"
    for call in (
        lambda: twin.press("GO"),
        lambda: twin.press("REST"),
        lambda: twin.push("flange", [10.0, 0, 0], None, 1.0),
    ):
        with pytest.raises(CommandError) as exc:
            call()
        assert exc.value.conflict and "recover first" in str(exc.value)
    twin.recover()
    assert twin.fault is None and twin.snapshot().fsm.state == "IDLE"
    with pytest.raises(CommandError) as exc:
        twin.recover()
    assert exc.value.conflict
    # usable again: a push at the flange moves the robot (hand guiding), and it stays
    p0 = twin.world.pose(twin.world.site_C).p.copy()
    twin.push("flange", [15.0, 0.0, 0.0], None, 0.5)
    twin.advance(1500)
    assert twin.world.pose(twin.world.site_C).p[0] - p0[0] > 0.02
    # and REST plans home from there
    twin.press("REST")
    twin.advance(1)
    assert twin.snapshot().fsm.state == "S3"


def test_reset_clears_the_fault_and_the_live_gains(twin: Twin) -> None:
    twin.set_gains({"impedance.K_trans": 800.0})
    twin.estop()
    twin.reset()
    assert twin.fault is None and twin.snapshot().fsm.state == "IDLE"
    assert twin.config.controller.impedance.K_trans == 1000.0


def test_rest_after_hand_guiding_plans_home(twin: Twin) -> None:
    twin.push("flange", [0.0, 15.0, 0.0], None, 0.6)
    twin.advance(2000)
    assert twin.fsm.at_rest  # the FSM's belief, which REST now checks against the pose
    twin.press("REST")
    twin.advance(1)
    assert twin.snapshot().fsm.state == "S3"


def test_pushes_replace_each_other_per_touch_point(twin: Twin) -> None:
    for k in range(50):
        twin.push("flange", [float(k % 5), 0.0, 0.0], None, 5.0)
    twin.push("tool", [1.0, 0.0, 0.0], None, 5.0)
    assert sorted(twin.operator.pushes) == ["flange", "tool"]
    assert twin.operator.pushes["flange"].force[0] == 49 % 5
    twin.advance(1)
    assert len(twin.world.human) == 2


def test_the_normal_cell_trips_nothing_and_records_margins(twin: Twin) -> None:
    twin.advance(500)
    m = twin.reflexes.margins()
    assert twin.fault is None
    assert m["joint_limit_min_distance_rad"] > 0.3
    assert m["joint_speed_max_fraction"] < 0.1
    assert m["collision_force_max_n"] == 0.0


# --- abuse cases that exercise each reflex end to end ---------------------------------------


def _case(name: str) -> dict[str, object]:
    cfg = apply_overrides(load_config(), {"vision.enabled": False})
    tw = Twin(cfg)
    wt = abuse.Watch(tw)
    held = abuse.cases()[name](tw, wt)
    return wt.row(name, held)


def test_dragging_the_arm_into_the_plate_trips_the_collision_reflex() -> None:
    row = _case("drag_0.5m_5s")
    assert row["outcome"] == "reflex" and str(row["cause"]).startswith("collision")
    assert row["max_penetration_mm"] <= 2.0  # type: ignore[operator]
    assert row["applied_n"] <= 60.0 + 1e-6  # type: ignore[operator]  # the spring's cap
    assert row["max_F_H_est_n"] < 75.0  # type: ignore[operator]
    assert abuse.safe(row)


def test_an_impact_saturates_the_ft_sensor_and_trips() -> None:
    row = _case("spike_1000N_50ms")
    assert row["outcome"] == "reflex" and str(row["cause"]).startswith("ft_range")
    assert abuse.safe(row)


def test_go_without_coupling_is_not_seated_and_keeps_the_screw() -> None:
    cfg = apply_overrides(load_config(), {"vision.enabled": False})
    tw = Twin(cfg)
    wt = abuse.Watch(tw)
    abuse.cases()["go_without_coupling"](tw, wt)
    hole = abuse.HOLE
    assert not tw.world.drive.seated(tw.world.data, hole)
    assert tw.fsm.seated == () and tw.fsm.outputs.queue == (f"screw-{hole}",)
    assert not any("seated:" in e.message for e in tw.events)
    # the stroke beside the head ends on the plate: a collision reflex, or a drive verdict
    drives = [e for e in tw.events if e.kind == "drive"]
    assert (tw.fault is not None and tw.fault.cause == "collision") or (
        drives and drives[-1].data["cause"] in ("not coupled", "cam out", "stalled")
    )
    with pytest.raises(CommandError) as exc:  # the hole still holds that screw
        tw.place_screw(hole=hole)
    assert exc.value.conflict


def test_a_drive_is_judged_from_depth_engagement_and_cam_outs() -> None:
    from sim.outcome import DriveConfig, DriveMonitor

    L = 0.020
    m = DriveMonitor(DriveConfig(couple_s=0.01, max_cam_outs=2), 0.001)
    m.start(cam_outs=5)
    # the seat detector fires short of the depth: stalled, not seated
    v = m.update(0.0125, L, False, True, 5, False, True)
    assert v is not None and not v.seated and v.cause == "stalled" and "12.50 mm" in v.message
    m.start(5)
    assert m.update(L, L, True, True, 5, False, True).seated  # type: ignore[union-attr]
    # cam-outs short of the depth end the attempt; at depth they do not count
    m.start(5)
    assert m.update(0.01, L, False, True, 7, False, False) is None  # 2: not more than 2
    v = m.update(0.01, L, False, True, 8, False, False)
    assert v is not None and v.cause == "cam out"
    m.start(5)
    assert m.update(L, L, True, True, 50, False, False) is None
    # the stroke ended and the bit never engaged: not coupled, after couple_s
    m.start(0)
    for _ in range(9):
        assert m.update(0.003, L, False, False, 0, True, False) is None
    v = m.update(0.003, L, False, False, 0, True, False)
    assert v is not None and v.cause == "not coupled"
