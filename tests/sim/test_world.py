"""sim.world: the assembled cell's kinematics, statics and sensors."""

from __future__ import annotations

import numpy as np
import pytest

from sim.ft_sensor import FtSensorConfig
from sim.world import N_ARM, Q_HOME, World, WorldConfig

#: exact sensors: these tests compare readings with the model to the 0.05 N m / N level
EXACT = WorldConfig(torque_sensor_noise_nm=0.0, ft_sensor=FtSensorConfig(enabled=False))

# Modified DH (Craig) of the Panda, from the Franka documentation: (a, d, alpha) per joint.
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
]
D_FLANGE = 0.107


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _tr(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def dh_flange(q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for (a, d, alpha), qi in zip(DH, q, strict=True):
        T = T @ _rx(alpha) @ _tr(a, 0, 0) @ _rz(qi) @ _tr(0, 0, d)
    return T @ _tr(0, 0, D_FLANGE)


@pytest.fixture(scope="module")
def world() -> World:
    return World(EXACT)


def test_forward_kinematics_matches_dh_table(world: World) -> None:
    rng = np.random.default_rng(3)
    lo = world.model.jnt_range[
        [world.model.dof_jntid[i] for i in range(world.vs.start, world.vs.stop)]
    ]
    configs = [Q_HOME, np.zeros(N_ARM)] + [rng.uniform(lo[:, 0], lo[:, 1]) for _ in range(6)]
    for q in configs:
        world.reset(q)
        T = dh_flange(q)
        X_E = world.pose(world.site_E)
        assert np.linalg.norm(X_E.p - T[:3, 3]) < 1e-6
        assert np.abs(X_E.R - T[:3, :3]).max() < 1e-6


def test_gravity_compensation_holds_the_arm_still(world: World) -> None:
    world.reset()
    q0 = world.robot_state().q
    for _ in range(2000):
        st = world.robot_state()
        world.set_arm_torque(st.bias)
        world.step()
    st = world.robot_state()
    assert np.abs(st.q - q0).max() < 1e-4
    assert np.abs(st.dq).max() < 1e-3
    # Link-side torque sensors read the gravity torques at rest.
    assert np.allclose(st.tau_J, st.gravity, atol=0.05)


@pytest.mark.parametrize(
    "q",
    [Q_HOME, np.array([0.3, -0.4, 0.2, -2.0, 0.4, 1.2, -0.5])],
    ids=["tool-down", "tool-tilted"],
)
def test_ft_sensor_reads_the_drill_weight_and_moment(world: World, q: np.ndarray) -> None:
    world.reset(q)
    for _ in range(300):
        st = world.robot_state()
        world.set_arm_torque(st.bias)
        world.step()
    st = world.robot_state()
    R_T = st.X_T.R
    g_B = np.array([0.0, 0.0, -9.81])
    weight_T = R_T.T @ (world.tool_mass * g_B)  # force the tool exerts on the sensor, in X_T
    com_T = world.tool_com_T()
    assert np.allclose(st.ft_T[:3], weight_T, atol=0.05)
    assert np.allclose(st.ft_T[3:], np.cross(com_T, weight_T), atol=0.005)
    assert abs(world.tool_mass - 1.3) < 1e-9  # the paper's drill


def test_touch_points_split_the_two_sensors(world: World) -> None:
    """A push on the drill reaches the F/T sensor; one on the wrist does not."""
    readings = {}

    def hold(ticks: int) -> None:  # stiff joint PD: quasi-static, so no inertial F/T terms
        for _ in range(ticks):
            st = world.robot_state()
            world.set_arm_torque(st.bias + 2000.0 * (Q_HOME - st.q) - 30.0 * st.dq)
            world.step()

    for point in ("flange", "tool"):
        world.reset()
        hold(50)
        world.set_human_wrench(point, np.array([0.0, 0.0, 20.0]))
        hold(800)
        st = world.robot_state()
        weight_T = st.X_T.R.T @ np.array([0.0, 0.0, -9.81 * world.tool_mass])
        readings[point] = np.linalg.norm(st.ft_T[:3] - weight_T)
        world.clear_human_wrench()
    assert readings["flange"] < 0.05
    assert readings["tool"] == pytest.approx(20.0, abs=0.3)


def test_plate_tilt_tilts_the_holes() -> None:
    w = World(WorldConfig.model_validate({"table": {"tilt_deg": 12.0}}))
    z = w.hole_frame(0).R[:, 2]
    assert np.degrees(np.arccos(z @ [0, 0, 1.0])) == pytest.approx(12.0, abs=1e-6)


def test_default_cell_sensors_are_noisy_and_the_ft_saturates() -> None:
    """The cell's default: F/T with Mini45 noise, bias and range; tau_J with noise."""
    w = World()
    readings = []
    for _ in range(200):
        st = w.robot_state()
        readings.append(st.ft_T.copy())
        assert not st.ft_saturated
        w.set_arm_torque(st.gravity)
        w.step()
    r = np.array(readings[20:])  # after the first ticks (sensors settle from the reset)
    assert 0.08 < r[:, 2].std() < 0.2  # 1/8 N noise on Fz
    assert np.all(r.std(axis=0)[3:] > 1e-3)
    # a 700 N push along the tool axis: beyond the Mini45's 580 N on Fz
    w.set_human_wrench("tool", w.robot_state().X_T.R @ np.array([0.0, 0.0, 700.0]))
    w.set_arm_torque(w.robot_state().gravity)
    w.step()
    st = w.robot_state()
    assert st.ft_saturated
    assert np.all(np.abs(st.ft_T) <= np.array([290, 290, 580, 10, 10, 10.0]))
    assert np.any(np.abs(st.ft_T) == np.array([290, 290, 580, 10, 10, 10.0]))  # held at range


def test_impact_substeps_keep_the_tick_and_the_hand(monkeypatch: pytest.MonkeyPatch) -> None:
    """A tick split into substeps (sim.screw.impact; forced to 4 here) still advances exactly one
    tick, gives the timestep back, and applies the hand's push in every substep: the arm moves
    as it does in plain ticks (to the integration difference of the finer step)."""
    a, b = World(EXACT), World(EXACT)
    for w in (a, b):
        w.reset()
        w.set_human_wrench("tool", np.array([0.0, 0.0, -20.0]))
    monkeypatch.setattr(b.drive, "substeps", lambda data: 4)
    for _ in range(300):
        for w in (a, b):
            w.set_arm_torque(w.robot_state().bias)
            w.step()
    assert b.t == pytest.approx(a.t) and b.model.opt.timestep == a.dt
    moved = np.abs(a.robot_state().q - Q_HOME).max()
    assert moved > 1e-3
    assert np.abs(a.robot_state().q - b.robot_state().q).max() < 0.01 * moved  # 0.0031 measured


def test_robot_state_is_what_mujoco_holds_in_fresh_arrays() -> None:
    """Each field of robot_state() against MuJoCo's own read-outs at a moving, off-home state
    (τ_J and the F/T reading with their noise off): the one-pass gather puts every array where
    RobotState says, g(q) is the bias of the pose at rest (no velocity term), and no two fields
    share memory with MuJoCo or with each other."""
    import mujoco

    w = World(EXACT)
    m, d = w.model, w.data
    rng = np.random.default_rng(5)
    d.qpos[w.qs] = Q_HOME + rng.uniform(-0.3, 0.3, N_ARM)
    d.qvel[w.vs] = rng.uniform(-0.5, 0.5, N_ARM)
    mujoco.mj_forward(m, d)
    w.set_arm_torque(rng.uniform(-5, 5, N_ARM))
    mujoco.mj_step1(m, d)
    st = w.robot_state()
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    np.testing.assert_array_equal(st.q, d.qpos[w.qs])
    np.testing.assert_array_equal(st.dq, d.qvel[w.vs])
    np.testing.assert_array_equal(st.M, M[w.vs, w.vs] - np.diag(m.dof_armature[w.vs]))
    np.testing.assert_array_equal(st.bias, d.qfrc_bias[w.vs])
    np.testing.assert_array_equal(st.tau_cmd, w.tau_cmd)
    # g(q): MuJoCo's bias of the same pose at rest, from a second MjData (no velocity at all,
    # so no gyroscopic cvel × I cvel term either)
    rest = mujoco.MjData(m)
    rest.qpos[:] = d.qpos
    mujoco.mj_forward(m, rest)
    np.testing.assert_allclose(st.gravity, rest.qfrc_bias[w.vs], rtol=0, atol=1e-12)
    assert np.abs(st.bias - st.gravity).max() > 1e-2  # moving: the velocity terms are there
    np.testing.assert_array_equal(d.qvel[w.vs], st.dq)  # and the world's state is untouched
    for pose, site in ((st.X_E, w.site_E), (st.X_T, w.site_T), (st.X_C, w.site_C)):
        np.testing.assert_array_equal(pose.p, d.site_xpos[site])
        np.testing.assert_array_equal(pose.R, d.site_xmat[site].reshape(3, 3))
    for J, site in ((st.J_E, w.site_E), (st.J_C, w.site_C)):
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, site)
        np.testing.assert_array_equal(J, np.vstack([jp, jr])[:, w.vs])
    np.testing.assert_allclose(st.v_C, st.J_C @ st.dq, rtol=0, atol=1e-12)
    ft = -np.concatenate([d.sensordata[w.ft_f], d.sensordata[w.ft_t]])
    np.testing.assert_array_equal(st.ft_T, ft)
    arrays = [st.q, st.dq, st.tau_J, st.tau_cmd, st.M, st.bias, st.gravity, st.J_E, st.J_C]
    arrays += [st.v_C, st.ft_T, st.X_E.p, st.X_E.R, st.X_T.p, st.X_T.R, st.X_C.p, st.X_C.R]
    mj = (d.qpos, d.qvel, d.qfrc_bias, d.site_xpos, d.site_xmat, d.sensordata, w.tau_cmd)
    for a in arrays:
        assert not any(np.shares_memory(a, b) for b in mj)
    for i, a in enumerate(arrays):
        assert not any(np.shares_memory(a, b) for b in arrays[i + 1 :])


def test_the_ft_reading_in_the_state_is_the_sensors_own() -> None:
    """robot_state's F/T reading (compiled with the rest of the gather) against
    FtSensor.read of MuJoCo's sensor wrench, negated, in a twin world of the same seed: the
    same bias, noise draw, range and saturation flag, in range and past the 580 N on Fz."""
    a, b = World(seed=3), World(seed=3)
    for push in (40.0, 700.0):
        for w in (a, b):
            w.set_human_wrench("tool", w.data.site_xmat[w.site_T].reshape(3, 3)[:, 2] * push)
            w.step()
        st = a.robot_state()
        d = b.data
        r = b.ft_sensor.read(-np.concatenate([d.sensordata[b.ft_f], d.sensordata[b.ft_t]]))
        np.testing.assert_array_equal(st.ft_T, r.wrench)
        assert st.ft_saturated is r.saturated is (push > 580.0)
        assert np.abs(st.ft_T[2]) > 0.8 * min(push, 580.0)  # the push is in the reading


def test_tick_state_is_robot_state_in_the_worlds_own_buffer() -> None:
    """tick_state() measures what robot_state() does (the same values, the same draws of
    sensor noise: two worlds of one seed, one read each way, stay equal tick by tick), into
    arrays bound once: the next call overwrites them (the tick's consumers copy what they
    keep), while each robot_state() is new."""
    a, b = World(seed=4), World(seed=4)
    kept = []
    for _ in range(30):
        sa, sb = a.tick_state(), b.robot_state()
        for f in ("q", "dq", "tau_J", "tau_cmd", "M", "bias", "gravity", "J_E", "J_C", "v_C",
                  "ft_T"):  # fmt: skip
            np.testing.assert_array_equal(getattr(sa, f), getattr(sb, f), err_msg=f)
        for f in ("X_E", "X_T", "X_C"):
            np.testing.assert_array_equal(getattr(sa, f).p, getattr(sb, f).p)
            np.testing.assert_array_equal(getattr(sa, f).R, getattr(sb, f).R)
        assert (sa.t, sa.ft_saturated) == (sb.t, sb.ft_saturated)
        kept.append((sa, sb))
        for w, s in ((a, sa), (b, sb)):
            w.set_arm_torque(s.gravity + 0.5)  # off balance: the arm moves
            w.step()
    (first_a, first_b), (last_a, last_b) = kept[0], kept[-1]
    assert first_a is last_a and first_a.q is last_a.q  # one state, one buffer, overwritten
    assert last_a.t == last_b.t > first_b.t  # its time follows the world's
    assert not np.shares_memory(first_b.q, last_b.q)  # robot_state: a sample to keep
    assert np.abs(first_b.q - last_b.q).max() > 1e-4
