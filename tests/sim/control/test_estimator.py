"""Estimators: momentum observer on a MuJoCo arm, tool compensation against MuJoCo's F/T sensor."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from pydantic import ValidationError

from sim.control.estimator import (
    FirstOrderFilter,
    MomentumObserver,
    WrenchMap,
    human_wrench,
    rotate_wrench,
    shift_wrench,
    wrench_from_joint_torques,
    wrench_to_base,
)
from sim.control.state import Pose
from sim.control.tool import ToolCompensator, ToolParams, infer_reading
from sim.so3 import exp as so3_exp

DT = 0.001

# A 7-DoF arm with link masses and offsets (Coriolis and Ṁ matter), a flange and a tip site.
ARM_XML = """
<mujoco>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler"/>
  <default><geom contype="0" conaffinity="0"/><joint damping="0" armature="0"/></default>
  <worldbody>
    <body name="l1" pos="0 0 0.33">
      <joint name="j1" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.05" mass="3.0"/>
      <body name="l2" pos="0 0 0.2">
        <joint name="j2" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.04" mass="2.5"/>
        <body name="l3" pos="0 0 0.3">
          <joint name="j3" axis="0 0 1"/>
          <geom type="capsule" fromto="0 0 0 0.08 0 0.1" size="0.04" mass="2.0"/>
          <body name="l4" pos="0.08 0 0.1">
            <joint name="j4" axis="0 -1 0"/>
            <geom type="capsule" fromto="0 0 0 -0.08 0 0.3" size="0.04" mass="2.0"/>
            <body name="l5" pos="-0.08 0 0.3">
              <joint name="j5" axis="0 0 1"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.035" mass="1.5"/>
              <body name="l6" pos="0 0 0.1">
                <joint name="j6" axis="0 -1 0"/>
                <geom type="capsule" fromto="0 0 0 0.09 0 0" size="0.035" mass="1.0"/>
                <body name="l7" pos="0.09 0 0" quat="0 1 0 0">
                  <joint name="j7" axis="0 0 1"/>
                  <geom type="cylinder" fromto="0 0 0 0 0 0.1" size="0.03" mass="1.3"/>
                  <site name="flange" pos="0 0 0.1"/>
                  <site name="tip" pos="0.01 0 0.25"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

Q0 = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])


def _arm() -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_string(ARM_XML)
    d = mujoco.MjData(m)
    d.qpos[:] = Q0
    mujoco.mj_forward(m, d)
    return m, d


def _jac(m: mujoco.MjModel, d: mujoco.MjData, site: str) -> np.ndarray:
    J = np.zeros((6, m.nv))
    mujoco.mj_jacSite(m, d, J[:3], J[3:], m.site(site).id)
    return J


def _run_arm(F_ext: np.ndarray, t_on: float, t_end: float, amp: float = 0.3, hz: float = 0.2):
    """Sinusoidal joint motion (amp [rad], hz); F_ext (6,) applied at the tip from t_on.

    Yields per tick: t, estimated τ_ext -> wrench about the tip, the wrench actually applied
    during the last step, the arm data.
    """
    m, d = _arm()
    obs = MomentumObserver(100.0, DT)
    tip = m.site("tip").id
    body = m.site_bodyid[tip]
    M = np.zeros((7, 7))
    tau_prev = np.zeros(7)
    applied_prev = np.zeros(6)
    first = True
    for k in range(round(t_end / DT)):
        t = k * DT
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        bias = d.qfrc_bias.copy()
        if first:
            obs.reset(M, d.qvel)
            first = False
            tau_ext = np.zeros(7)
        else:
            tau_ext = obs.update(tau_prev, M, d.qvel.copy(), bias)
        J_C = _jac(m, d, "tip")
        yield t, wrench_from_joint_torques(J_C, tau_ext), applied_prev, m, d, tau_ext
        # command: track a moving reference (the "motor" torque τ_J)
        q_ref = Q0 + amp * np.sin(2 * np.pi * hz * t + np.arange(7))
        tau = M @ (400.0 * (q_ref - d.qpos) - 40.0 * d.qvel) + bias  # computed torque
        applied = F_ext if t >= t_on else np.zeros(6)
        qfrc = np.zeros(7)
        mujoco.mj_applyFT(m, d, applied[:3], applied[3:], d.site_xpos[tip], body, qfrc)
        d.qfrc_applied[:] = tau + qfrc
        mujoco.mj_step(m, d)
        tau_prev, applied_prev = tau, applied


def test_observer_quasi_static_error_while_moving() -> None:
    """Slow motion (|q̇| ≲ 0.4 rad/s): Ṁ and Coriolis are in the loop, the lag is small."""
    F = np.array([12.0, -6.0, 9.0, 0.6, -0.4, 0.3])
    errs_f, errs_m = [], []
    for t, F_est, F_true, *_ in _run_arm(F, t_on=0.3, t_end=1.2):
        if t > 0.6 or 0.1 < t < 0.3:  # settled, with and without the external wrench
            errs_f.append(np.linalg.norm(F_est[:3] - F_true[:3]))
            errs_m.append(np.linalg.norm(F_est[3:] - F_true[3:]))
    assert max(errs_f) < 1.0
    assert max(errs_m) < 0.1


def test_observer_step_settles_within_bandwidth() -> None:
    """First-order response: 95 % of a step after 3/K_O (K_O = 100 rad/s -> 30 ms)."""
    F = np.array([0.0, 15.0, -10.0, 0.0, 0.5, 0.0])
    t_on = 0.4
    t_95 = t_on + 3.0 / 100.0
    frac_at, frac_early = None, None
    for t, F_est, _, *_ in _run_arm(F, t_on=t_on, t_end=t_95 + 0.01, amp=0.0):
        frac = float(F_est @ F / (F @ F))
        if abs(t - (t_on + 0.01)) < DT / 2:
            frac_early = frac
        if abs(t - t_95 - DT) < DT / 2:  # one tick: the step acts during the step before
            frac_at = frac
    assert frac_early is not None and frac_at is not None
    assert frac_early < 0.7  # a low-pass, not an instantaneous estimate
    assert frac_at >= 0.95


def test_wrench_map_cached_matches_solve_and_reference_point() -> None:
    m, d = _arm()
    J_E, J_C = _jac(m, d, "flange"), _jac(m, d, "tip")
    F_C = np.array([3.0, -2.0, 7.0, 0.2, 0.1, -0.3])
    tau = J_C.T @ F_C
    wm = WrenchMap(refresh_every=5)
    wm.reset(J_C)
    np.testing.assert_allclose(wm.map(J_C, tau), F_C, atol=1e-9)
    # the same joint torques read at the flange: the same wrench, moment about X_E
    F_E = wrench_from_joint_torques(J_E, tau)
    np.testing.assert_allclose(F_E, shift_wrench(F_C, d.site_xpos[1], d.site_xpos[0]), atol=1e-9)
    scaled = WrenchMap(scale=100.0)
    scaled.reset(J_C)
    np.testing.assert_allclose(scaled.map(J_C, tau / 100.0), F_C, atol=1e-9)


def test_observer_rejects_bad_gain() -> None:
    with pytest.raises(ValueError):
        MomentumObserver(0.0)
    with pytest.raises(ValueError):
        MomentumObserver(2000.0, dt=0.001)


def test_observer_vector_gain_matches_scalar() -> None:
    rng = np.random.default_rng(3)
    A = rng.standard_normal((7, 7))
    M = A @ A.T + np.eye(7)
    a, b = MomentumObserver(80.0), MomentumObserver(np.r_[np.full(6, 80.0), 80.0 + 1e-12])
    for obs in (a, b):
        obs.reset(M, np.zeros(7))
    for _ in range(20):
        dq, tj, bias = rng.standard_normal((3, 7))
        np.testing.assert_allclose(a.update(tj, M, dq, bias), b.update(tj, M, dq, bias))


def test_first_order_filter_matches_observer_discretisation() -> None:
    f = FirstOrderFilter(6, 100.0, DT)
    x = np.ones(6)
    for _ in range(30):
        y = f.update(x)
    np.testing.assert_allclose(y, 1.0 - 0.9**30)


# --------------------------------------------------------------------------------------------
# wrench transforms
# --------------------------------------------------------------------------------------------


def test_shift_wrench_equals_moment_of_point_forces() -> None:
    rng = np.random.default_rng(0)
    pts, fs = rng.standard_normal((4, 3)), rng.standard_normal((4, 3))
    a, b = rng.standard_normal(3), rng.standard_normal(3)

    def about(p: np.ndarray) -> np.ndarray:
        return np.concatenate((fs.sum(0), np.cross(pts - p, fs).sum(0)))

    np.testing.assert_allclose(shift_wrench(about(a), a, b), about(b), atol=1e-12)


def test_rotate_and_wrench_to_base() -> None:
    R = so3_exp(np.array([0.3, -1.2, 0.5]))
    p_T = np.array([0.4, 0.1, 0.6])
    F_T = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    F_B = rotate_wrench(F_T, R)
    np.testing.assert_allclose(F_B[:3], R @ F_T[:3])
    np.testing.assert_allclose(F_B[3:], R @ F_T[3:])
    p_ref = np.array([0.4, 0.1, 0.4])
    got = wrench_to_base(F_T, Pose(p_T, R), p_ref)
    np.testing.assert_allclose(got, shift_wrench(F_B, p_T, p_ref))


# --------------------------------------------------------------------------------------------
# tool compensation against MuJoCo's force/torque sensor
# --------------------------------------------------------------------------------------------

TOOL_XML = """
<mujoco>
  <option gravity="0 0 -9.81" timestep="0.001"/>
  <worldbody>
    <body name="flange" pos="0.3 -0.2 0.8" quat="{quat}">
      {joint}
      <inertial pos="0 0 0" mass="0.8" diaginertia="0.01 0.01 0.01"/>
      <body name="tool" pos="0 0 0.03">
        <site name="ft" pos="0 0 0"/>
        <inertial pos="0.02 -0.01 0.07" mass="1.3" diaginertia="0.004 0.004 0.002"/>
        <site name="tip" pos="0 0 0.2"/>
      </body>
    </body>
  </worldbody>
  <sensor><force site="ft"/><torque site="ft"/></sensor>
</mujoco>
"""
TOOL = ToolParams(mass_kg=1.3, com_T=(0.02, -0.01, 0.07))


def _tool_model(quat: str = "0.3 0.8 -0.2 0.4", joint: str = ""):
    m = mujoco.MjModel.from_xml_string(TOOL_XML.format(quat=quat, joint=joint))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def _pose(d: mujoco.MjData, site: int) -> Pose:
    return Pose(d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy())


@pytest.mark.parametrize("quat", ["1 0 0 0", "0 1 0 0", "0.3 0.8 -0.2 0.4", "0.7 0 0.7 0.1"])
def test_tool_at_rest_reads_zero_and_sign_is_inferred(quat: str) -> None:
    _, d = _tool_model(quat)
    X_T = _pose(d, 0)
    raw = d.sensordata.copy()  # MuJoCo: the sensor (parent) acting on the tool (child)
    assert infer_reading(raw, X_T.R, TOOL) == "sensor_on_tool"
    assert infer_reading(-raw, X_T.R, TOOL) == "tool_on_sensor"
    mj = ToolCompensator(TOOL, reading="sensor_on_tool")
    np.testing.assert_allclose(mj.external_T(raw, X_T.R), 0.0, atol=1e-9)
    np.testing.assert_allclose(mj.external_at(raw, X_T, X_T.p), 0.0, atol=1e-9)
    ours = ToolCompensator(TOOL)  # default: the tool acting on the sensor
    np.testing.assert_allclose(ours.external_T(-raw, X_T.R), 0.0, atol=1e-9)
    np.testing.assert_allclose(ours.weight_wrench_T(X_T.R), -raw, atol=1e-9)


@pytest.mark.parametrize("reading", ["tool_on_sensor", "sensor_on_tool"])
def test_force_pushing_on_tool_gives_plus_f(reading: str) -> None:
    """A push ON the tool (e.g. the screw pushing the bit back) reads +f at its point."""
    m, d = _tool_model()
    tool_body = m.body("tool").id
    f = np.array([3.0, -4.0, 25.0])
    tq = np.array([0.2, 0.0, -0.1])
    d.xfrc_applied[tool_body, :3] = f  # MuJoCo applies xfrc at the body's COM
    d.xfrc_applied[tool_body, 3:] = tq
    mujoco.mj_forward(m, d)
    raw = d.sensordata.copy() * (1.0 if reading == "sensor_on_tool" else -1.0)
    X_T, X_C = _pose(d, 0), _pose(d, 1)
    p_com = d.xipos[tool_body]
    truth_C = np.concatenate((f, tq + np.cross(p_com - X_C.p, f)))
    comp = ToolCompensator(TOOL, reading=reading)  # type: ignore[arg-type]
    np.testing.assert_allclose(comp.external_at(raw, X_T, X_C.p), truth_C, atol=1e-9)
    out = np.empty(6)
    comp.external_at(raw, X_T, X_C.p, out=out)
    np.testing.assert_allclose(out, truth_C, atol=1e-9)


def test_two_point_fast_path_matches_external_at() -> None:
    m, d = _tool_model()
    tool_body = m.body("tool").id
    d.xfrc_applied[tool_body] = [3.0, -1.0, 12.0, 0.1, -0.2, 0.05]
    mujoco.mj_forward(m, d)
    raw = -d.sensordata.copy()  # tool on sensor
    X_T, X_C = _pose(d, 0), _pose(d, 1)
    p_E = X_T.p + X_T.R @ np.array([0.0, 0.0, -0.03])  # a point up the flange
    comp = ToolCompensator(TOOL)
    comp.bind_points(X_T, p_E, X_C.p)
    F12 = comp.external_two(raw, X_T.R)
    np.testing.assert_allclose(F12[:6], comp.external_at(raw, X_T, p_E), atol=1e-12)
    np.testing.assert_allclose(F12[6:], comp.external_at(raw, X_T, X_C.p), atol=1e-12)


def test_human_wrench_separates_hand_from_tool_contact_in_the_cell() -> None:
    """The assembled cell, exact sensors, arm held still: a hand pushes on the flange while a
    force acts on the drill (a tool contact). F^E from the joint torque sensors sees both, the
    F/T sensor only the tool's; their difference, Eq. (7), is the hand's wrench about X_E."""
    from sim.ft_sensor import FtSensorConfig
    from sim.world import Q_HOME, World, WorldConfig

    w = World(WorldConfig(torque_sensor_noise_nm=0.0, ft_sensor=FtSensorConfig(enabled=False)))
    f_hand = np.array([6.0, -4.0, 3.0])
    f_tool = np.array([0.0, 5.0, 25.0])  # at the drill's centre of mass
    drill = w.model.body("drill").id
    apply_drive = w.drive.apply

    def with_tool_force(data: mujoco.MjData, qfrc: np.ndarray) -> None:
        apply_drive(data, qfrc)
        data.xfrc_applied[drill, :3] += f_tool

    w.drive.apply = with_tool_force  # type: ignore[method-assign]
    w.drive.any_placed = True  # World clears xfrc_applied each tick only then
    w.set_human_wrench("flange", f_hand)
    for _ in range(1500):  # stiff joint PD: quasi-static
        st = w.robot_state()
        w.set_arm_torque(st.bias + 2000.0 * (Q_HOME - st.q) - 40.0 * st.dq)
        w.step()
    st = w.robot_state()
    assert np.abs(st.dq).max() < 1e-4
    p_E = st.X_E.p
    F_E = wrench_from_joint_torques(st.J_E, st.gravity - st.tau_J)  # about X_E, in X_B
    tool = ToolParams(mass_kg=w.tool_mass, com_T=tuple(w.tool_com_T()))
    comp = ToolCompensator(tool)
    F_T = comp.external_at(st.ft_T, st.X_T, p_E)
    F_H = human_wrench(F_E, F_T)
    touch = w.data.site_xpos[w.touch_site["flange"]]
    expected = np.concatenate((f_hand, np.cross(touch - p_E, f_hand)))
    np.testing.assert_allclose(F_H, expected, atol=0.05)
    # and the tool force is in F^T, not in F_H
    com = w.data.xipos[drill]
    np.testing.assert_allclose(F_T[:3], f_tool, atol=0.05)
    np.testing.assert_allclose(F_T[3:], np.cross(com - p_E, f_tool), atol=0.01)


def test_inertial_compensation_of_accelerating_tool() -> None:
    """Slide joint along x: a push accelerates arm + tool; m·a must not count as contact."""
    m, d = _tool_model("1 0 0 0", joint='<joint name="s" type="slide" axis="1 0 0"/>')
    tool_body = m.body("tool").id
    f = np.array([5.0, 0.0, 0.0])
    d.xfrc_applied[tool_body, :3] = f
    comp = ToolCompensator(TOOL, reading="sensor_on_tool")
    a_est = np.zeros(3)
    for _ in range(200):  # constant acceleration: the finite difference converges
        mujoco.mj_forward(m, d)
        X_T, X_C = _pose(d, 0), _pose(d, 1)
        v_C = np.concatenate((d.qvel[0] * np.array([1.0, 0.0, 0.0]), np.zeros(3)))
        a_est = comp.com_acceleration(X_T, X_C, v_C)
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    raw = d.sensordata.copy()
    a_true = np.array([d.qacc[0], 0.0, 0.0])
    np.testing.assert_allclose(a_est, a_true, atol=1e-3)
    without = comp.external_T(raw, X_T.R)
    with_a = comp.external_T(raw, X_T.R, a_com_B=a_true)
    np.testing.assert_allclose(with_a[:3], f, atol=1e-6)
    assert abs(without[0] - f[0]) > 1.0  # the uncompensated reading is off by m·a


def test_tool_params_validation() -> None:
    with pytest.raises(ValidationError):
        ToolParams(mass_kg=-1.0)
    with pytest.raises(ValidationError):
        ToolParams(com_T=(0.0, float("nan"), 0.0))
    with pytest.raises(ValueError):
        ToolCompensator(reading="upside_down")  # type: ignore[arg-type]
    p = ToolParams()
    with pytest.raises(ValidationError):
        p.mass_kg = 2.0  # type: ignore[misc]


def test_wrench_map_is_damped_only_near_a_singularity() -> None:
    rng = np.random.default_rng(3)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(7, 7)))
    sv = np.array([1.9, 1.8, 0.9, 0.4, 0.3, 0.2])
    J = (U * sv) @ V[:6]
    wm = WrenchMap(sv_threshold=0.01, damping_max=0.01)
    wm.refresh(J)
    F = np.array([10.0, -5.0, 3.0, 0.5, -0.2, 0.1])
    assert np.allclose(wm.P @ (J.T @ F), F, atol=1e-9)  # regular: the exact least squares
    # one direction almost lost (σ = 1e-4): the undamped estimate would amplify a torque error
    # there by 1/σ = 1e4; the damped one stays bounded (≤ 1/(2 λ_max) = 50 per N·m)
    sv_s = sv.copy()
    sv_s[-1] = 1e-4
    J_s = (U * sv_s) @ V[:6]
    wm.refresh(J_s)
    assert wm.sigma_min == pytest.approx(1e-4)
    err = V[5] * 0.01  # a 0.01 N·m joint-torque error along the lost direction
    assert np.linalg.norm(wm.P @ err) < 0.01 * 50.0 + 1e-9
    assert np.linalg.norm(np.linalg.pinv(J_s.T) @ err) > 50.0  # what the old map gave
