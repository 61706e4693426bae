"""ContactAdaptiveController end to end on a 7-DoF linear arm (numpy): the paper's behaviours."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from sim.control.adaptive import PAPER_KF_S, AdaptiveConfig, kf_to_base
from sim.control.controller import ContactAdaptiveController, ControllerConfig
from sim.control.impedance import CartesianImpedance, ImpedanceConfig
from sim.control.state import Pose, RobotState
from sim.control.tool import ToolParams
from sim.so3 import exp as so3_exp

DT = 0.001
rng = np.random.default_rng(5)
J0 = np.hstack((np.diag([0.6, 0.7, 0.5, 1.0, 1.0, 1.0]), np.zeros((6, 1))))
J0 += 0.15 * rng.standard_normal((6, 7))
A0 = rng.standard_normal((7, 7))
M0 = 0.02 * A0 @ A0.T + np.diag([1.5, 1.5, 1.0, 0.8, 0.1, 0.08, 0.03])
G0 = np.array([0.0, -20.0, 0.5, 15.0, 0.2, 1.0, 0.0])  # "gravity" torque, arm + drill
R0 = so3_exp(np.array([np.pi, 0.0, 0.0]))  # the bit points down (z of X_C = −z of X_B)
P0 = np.array([0.5, 0.0, 0.3])
TOOL = ToolParams(mass_kg=1.3, com_T=(0.0, 0.01, 0.07))
KF_SCREW = kf_to_base(np.array(PAPER_KF_S), np.eye(3))  # screw axis along z of X_B


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


M0_INV = np.linalg.inv(M0)


class LinearArm:
    """M q̈ = τ + J_Cᵀ F_tip + J_Eᵀ F_hand − g with constant M, J_C; X_C = P0 + J_lin q, R from
    ω = J_ang q̇. Flange X_E 0.2 m and sensor X_T 0.17 m up the bit from the tip. F_tip (about
    X_C) acts on the tool, so the F/T sensor sees it; F_hand (about X_E) acts on the robot."""

    def __init__(self, wall: bool = False) -> None:
        self.q, self.dq, self.R = np.zeros(7), np.zeros(7), R0.copy()
        self.tau_J = G0.copy()
        self.wall = wall
        self.wall_z = float(P0[2])  # screw head at the tip's start
        self.F_tip_last = np.zeros(6)
        self._frames()

    def _frames(self) -> None:
        p_C = P0 + J0[:3] @ self.q
        z = self.R[:, 2]
        p_E, p_T = p_C - 0.2 * z, p_C - 0.17 * z
        self.J_E = J0.copy()
        self.J_E[:3] -= _skew(p_E - p_C) @ J0[3:]
        R = self.R.copy()
        self.X_C, self.X_E, self.X_T = Pose(p_C, R), Pose(p_E, R), Pose(p_T, R)
        self.v_C = J0 @ self.dq

    def tip_force(self) -> np.ndarray:
        if not self.wall:
            return np.zeros(6)
        pen = self.wall_z - self.X_C.p[2]
        f = max(0.0, 2e4 * pen - 150.0 * self.v_C[2]) if pen > 0.0 else 0.0  # ζ ≈ 0.3
        return np.array([0.0, 0.0, f, 0.0, 0.0, 0.0])

    def _ft(self, F_tip: np.ndarray) -> np.ndarray:
        X_C, X_T = self.X_C, self.X_T
        f_T = X_T.R.T @ F_tip[:3]
        m_T = X_T.R.T @ (F_tip[3:] + np.cross(X_C.p - X_T.p, F_tip[:3]))
        # the tool's weight as the sensor reads it (tool on sensor), written out here rather
        # than taken from the controller's own compensator: force m g in X_T, moment c x f
        w_f = X_T.R.T @ np.array([0.0, 0.0, -9.81 * TOOL.mass_kg])
        w_m = np.cross(np.asarray(TOOL.com_T), w_f)
        return np.concatenate((w_f + f_T, w_m + m_T))

    def state(self, F_tip: np.ndarray, t: float) -> RobotState:
        """Like sim.world (mj_step1/mj_step2): τ_J and the F/T sample belong to the last step."""
        X_T = self.X_T
        ft = self._ft(self.F_tip_last)  # (resolved with the current frames)
        return RobotState(
            q=self.q,
            dq=self.dq,
            tau_J=self.tau_J,
            tau_cmd=self.tau_J,
            M=M0,
            bias=G0,
            gravity=G0,
            X_E=self.X_E,
            X_T=X_T,
            X_C=self.X_C,
            J_E=self.J_E,
            J_C=J0,
            v_C=self.v_C,
            ft_T=ft,
            t=t,
        )

    def step(self, tau: np.ndarray, F_tip: np.ndarray, F_hand: np.ndarray) -> None:
        self.F_tip_last = F_tip  # what the F/T sensor reads for this step, at the next tick
        tau_ext = J0.T @ F_tip + self.J_E.T @ F_hand
        self.dq = self.dq + DT * (M0_INV @ (tau + tau_ext - G0))
        self.q = self.q + DT * self.dq
        self.R = so3_exp(DT * (J0[3:] @ self.dq)) @ self.R
        self.tau_J = tau  # the joint torque sensors read what acted over the step
        self._frames()


def quintic(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def simulate(ctrl, T, plan, hand=None, tip=None, kf=None, arm=None):
    """Closed loop; plan(t) -> Pose, hand(t)/tip(t) -> external wrenches. Returns the log."""
    arm = LinearArm() if arm is None else arm
    log = []
    for k in range(round(T / DT)):
        t = k * DT
        F_tip = arm.tip_force() if tip is None else tip(t)
        F_hand = np.zeros(6) if hand is None else hand(t)
        s = arm.state(F_tip, t)
        out = ctrl.update(s, plan(t), None, kf)
        log.append((t, s, out, F_tip))
        arm.step(out.tau, F_tip, F_hand)
    return log


def rest(t: float) -> Pose:
    return Pose(P0.copy(), R0.copy())


# ---- behaviour 1: free space = impedance -------------------------------------------------------


def test_free_space_is_exactly_the_impedance_controller() -> None:
    def plan(t: float) -> Pose:
        s = quintic(t / 0.6)
        return Pose(P0 + np.array([0.05 * s, -0.03 * s, 0.02 * s]), so3_exp([0, 0.1 * s, 0]) @ R0)

    adaptive = ContactAdaptiveController(dt=DT)
    baseline = ContactAdaptiveController(ControllerConfig(mode="impedance"), dt=DT)
    bare = CartesianImpedance(ImpedanceConfig(), dt=DT)
    arm_a, arm_b = LinearArm(), LinearArm()
    for k in range(800):
        t = k * DT
        s_a, s_b = arm_a.state(np.zeros(6), t), arm_b.state(np.zeros(6), t)
        if k == 0:
            bare.reset(s_b)
        out_a = adaptive.update(s_a, plan(t), None, KF_SCREW)
        out_b = baseline.update(s_b, plan(t), None, KF_SCREW)
        np.testing.assert_array_equal(out_a.tau, out_b.tau)
        np.testing.assert_array_equal(out_b.tau, bare.torque(s_b, plan(t).p, plan(t).R, None))
        assert not (out_a.x_d.any() or out_a.x_q.any() or out_a.E.any())
        np.testing.assert_array_equal(out_a.x_c.p, plan(t).p)
        arm_a.step(out_a.tau, np.zeros(6), np.zeros(6))
        arm_b.step(out_b.tau, np.zeros(6), np.zeros(6))
    # and it tracks the plan
    assert np.linalg.norm(arm_a.X_C.p - plan(1.0).p) < 2e-3


# ---- behaviour 2: human push integrates and stays ----------------------------------------------


def push_y(t: float) -> np.ndarray:
    return np.array([0.0, 10.0, 0.0, 0.0, 0.0, 0.0]) if 0.2 <= t < 0.7 else np.zeros(6)


def test_human_push_moves_the_robot_and_it_stays() -> None:
    cfg = AdaptiveConfig()
    log = simulate(ContactAdaptiveController(dt=DT), 2.7, rest, hand=push_y)
    p = np.array([s.X_C.p for _, s, _, _ in log])
    out_end = log[-1][2]
    moved = p[-1] - P0
    # x_d integrated the push: ≈ (|F| − deadband)·0.5 s / (K_f1·dt)
    expected = (10.0 - cfg.deadband_force) * 0.5 / (cfg.K_f1_trans * DT)
    assert 0.85 * expected < out_end.x_d[1] < 1.1 * expected
    # the robot went there and stays there after the human let go
    assert abs(moved[1] - out_end.x_d[1]) < 1e-3
    assert np.linalg.norm(p[-1] - p[-1000]) < 5e-4  # the last second: no drift back
    assert np.linalg.norm(out_end.x_d[3:]) < 1e-3  # a push at the flange does not tilt
    assert np.linalg.norm(out_end.x_q) < 1e-4  # the F/T sensor did not see the human
    F_H = np.array([o.F_H for _, _, o, _ in log])
    assert F_H[600, 1] > 9.0 and abs(F_H[-1]).max() < 1.0
    # the baseline impedance controller springs back
    baseline = ContactAdaptiveController(ControllerConfig(mode="impedance"), dt=DT)
    log_imp = simulate(baseline, 2.7, rest, hand=push_y)
    assert np.linalg.norm(log_imp[-1][1].X_C.p - P0) < 1e-3


def test_guiding_stops_as_the_joints_near_their_speed_limits() -> None:
    """The human term's integration is scaled by sim.safety.guide_scale of q̇ against
    ``guide_dq_max`` (the twin sets its reflexes' dq_max): with no limit (inf, the default) the
    push of the test above goes in full; with limits so low that any motion is beyond 90 % of
    them, x_d stops growing as soon as the arm moves."""
    free = ContactAdaptiveController(dt=DT)
    assert np.isinf(free.guide_dq_max).all()
    x_free = simulate(free, 0.6, rest, hand=push_y)[-1][2].x_d[1]
    capped = ContactAdaptiveController(dt=DT)
    capped.guide_dq_max[:] = 1e-9  # rad/s
    x_capped = simulate(capped, 0.6, rest, hand=push_y)[-1][2].x_d[1]
    assert x_free > 0.02  # m
    assert 0.0 <= x_capped < 0.1 * x_free  # (measured 0.05: it grows only until the arm moves)


def test_the_anti_windup_called_after_a_tick_leaves_its_output_alone() -> None:
    """AdaptiveLaw.hold_human corrects x_d, but not the x_d that the last ControlOutput
    handed out (a fresh array, never touched again): during a push, with a lag along the
    push beyond its limit, the correction is made and the output keeps its value."""
    ctrl = ContactAdaptiveController(dt=DT)
    out = simulate(ctrl, 0.6, rest, hand=push_y)[-1][2]
    law = ctrl.law
    u = law._O_inc[:3] / np.linalg.norm(law._O_inc[:3])  # the push's increment, along y
    x_d = out.x_d.copy()
    corr = law.hold_human(np.r_[u, 0.0, 0.0, 0.0])  # 1 m of lag: far beyond the limit
    assert corr is not None and corr[1] > 0.0
    np.testing.assert_array_equal(out.x_d, x_d)


def test_each_output_is_its_own_array_and_replace_copies() -> None:
    """A ControlOutput's fields read one array that is new each tick: a later tick leaves an
    earlier output's values alone, and _replace writes the given fields into a copy (the brake
    reports its own torque and a command at the arm) and keeps the rest."""
    ctrl = ContactAdaptiveController(dt=DT)
    log = simulate(ctrl, 0.6, rest, hand=push_y)
    first, last = log[-2][2], log[-1][2]
    assert first.out is not last.out and not np.shares_memory(first.out, last.out)
    assert not np.array_equal(first.F_H, last.F_H)  # the push changes F_H from tick to tick
    fields = {f: np.array(getattr(first, f), copy=True) for f in ("tau", "x_d", "F_H")}
    simulate(ctrl, 0.01, rest)  # more ticks of the same controller
    for f, v in fields.items():
        np.testing.assert_array_equal(getattr(first, f), v)
    here = Pose(np.array([0.1, 0.2, 0.3]), so3_exp(np.array([0.0, 0.3, 0.0])))
    tau = np.arange(7.0)
    braked = last._replace(tau=tau, x_c=here, x_d=np.zeros(6))
    np.testing.assert_array_equal(braked.tau, tau)
    np.testing.assert_array_equal(braked.x_c.p, here.p)
    np.testing.assert_array_equal(braked.x_c.R, here.R)
    np.testing.assert_array_equal(braked.x_d, np.zeros(6))
    np.testing.assert_array_equal(braked.F_H, last.F_H)  # not replaced: kept
    assert not np.array_equal(last.tau, tau) and np.abs(last.x_d).max() > 0.0  # original kept
    with pytest.raises(TypeError, match="no field 'tao'"):
        last._replace(tao=tau)
    with pytest.raises(ValueError, match=r"x_d must have shape \(6,\), got \(\)"):
        last._replace(x_d=1.0)  # no broadcasting into a field


# ---- behaviour 3: force on the tool ------------------------------------------------------------


def press_tool(t: float) -> np.ndarray:
    """An operator pushes on the bit (seen by the F/T sensor and the joints alike)."""
    return np.array([6.0, -6.0, 20.0, 0.0, 0.0, 0.0]) if 0.2 <= t < 0.7 else np.zeros(6)


@pytest.mark.parametrize("matched", [True, False])
def test_force_on_tool_moves_only_x_q(matched: bool) -> None:
    ctrl = ContactAdaptiveController(ControllerConfig(match_observer_filter=matched), dt=DT)
    log = simulate(ctrl, 0.7, rest, tip=press_tool, kf=KF_SCREW)
    _, s, out, _ = log[-1]
    np.testing.assert_allclose(out.F_ext_T[:3], press_tool(0.5)[:3], atol=1e-6)
    x_d = np.array([o.x_d for _, _, o, _ in log])
    if not matched:  # F_ext^E lags F_ext^T: a step leaks into x_d without the matched filter
        assert np.abs(x_d[:, :3]).max() > 5e-4
        return
    assert np.abs(x_d).max() < 1e-4  # Eq. (7): F_H = 0, x_d is not updated
    assert abs(out.x_q[2]) > 0.05 and np.abs(out.x_q[:2]).max() < 1e-9  # compliant along z only
    d = s.X_C.p - P0
    assert d[2] > 0.05  # the bit gave way along the screw axis ...
    assert np.abs(d[:2]).max() < 1.5 * 6.0 / 1000.0  # ... stayed stiff (K_d) across it
    np.testing.assert_allclose(out.E, out.x_d + out.x_q)


# ---- behaviour 4: screwing ---------------------------------------------------------------------


def screw_plan(t: float) -> Pose:
    return Pose(P0 - np.array([0.0, 0.0, 0.15 * quintic(t / 5.0)]), R0.copy())


class ScrewArm(LinearArm):
    """The screw head recedes at 5 mm/s while the bit pushes on it, until seated (15 mm)."""

    def step(self, tau: np.ndarray, F_tip: np.ndarray, F_hand: np.ndarray) -> None:
        super().step(tau, F_tip, F_hand)
        if F_tip[2] > 0.5:
            self.wall_z = max(float(P0[2]) - 0.015, self.wall_z - 0.005 * DT)


def test_screwing_backs_off_and_keeps_minimal_contact() -> None:
    T = 7.0
    runs = {}
    for mode in ("impedance", "adaptive"):
        arm = ScrewArm(wall=True)
        ctrl = ContactAdaptiveController(ControllerConfig(mode=mode), dt=DT)  # type: ignore[arg-type]
        log = simulate(ctrl, T, screw_plan, kf=KF_SCREW, arm=arm)
        runs[mode] = (np.array([o.F_ext_T[2] for _, _, o, _ in log]), arm, log)
    F_imp, arm_imp, _ = runs["impedance"]
    F_ad, arm_ad, log_ad = runs["adaptive"]
    assert arm_imp.wall_z == arm_ad.wall_z == pytest.approx(P0[2] - 0.015)  # both seat it
    assert F_imp.max() > 100.0  # the stiff controller crushes the screw (paper: ≈ 110 N)
    assert F_ad.max() < 0.25 * F_imp.max()  # the adaptive one: paper ≈ 20 N
    assert F_ad[-500:].min() > 0.0 and F_ad[-500:].mean() < 3.0  # minimal, but in contact
    x_d = np.array([o.x_d for _, _, o, _ in log_ad])
    assert np.abs(x_d).max() < 2e-3  # the screw is not mistaken for the human


# ---- API ---------------------------------------------------------------------------------------


def test_outputs_are_fresh_arrays_and_mode_switch() -> None:
    ctrl = ContactAdaptiveController(dt=DT)
    arm = LinearArm()
    s = arm.state(np.zeros(6), 0.0)
    a = ctrl.update(s, rest(0.0), np.ones(6) * 0.01, KF_SCREW)
    b = ctrl.update(s, rest(0.0), None, None)
    for name in ("tau", "v_c", "x_d", "x_q", "E", "F_ext_E", "F_ext_T", "F_H"):
        assert not np.shares_memory(getattr(a, name), getattr(b, name)), name
    assert not np.shares_memory(a.x_c.p, b.x_c.p)
    np.testing.assert_allclose(a.v_c, 0.01)  # ẋ_p is passed through (Eq. (6))
    with pytest.raises(AttributeError):  # its fields are read-only properties
        a.tau = np.zeros(7)  # type: ignore[misc]
    ctrl.law.x_d_int = np.ones(6)
    ctrl.mode = "impedance"
    assert not ctrl.law.x_d_int.any()
    with pytest.raises(ValueError):
        ctrl.mode = "admittance"  # type: ignore[assignment]
    ctrl.reset(s)
    assert ctrl.tau_ext.shape == (7,)


def test_controller_config_validation() -> None:
    with pytest.raises(ValidationError):  # dt is the model's, not a gain
        ControllerConfig(impedance=ImpedanceConfig(dt=0.002))  # type: ignore[call-arg]
    with pytest.raises(ValueError, match="observer_gain"):
        ContactAdaptiveController(ControllerConfig(observer_gain=1000.0), dt=DT)
    with pytest.raises(ValidationError):
        ControllerConfig(mode="admittance")  # type: ignore[arg-type]
    with pytest.raises(ValidationError):
        ControllerConfig(ft_reading="upside_down")  # type: ignore[arg-type]
    assert math.isclose(ControllerConfig().adaptive.K_f1_trans, 1e5)


def test_the_compiled_tick_and_the_parts_share_one_workspace() -> None:
    """The controller's parts keep their arrays in the compiled tick's workspace (views of its
    slots, sim.kernels.control.W_FIELDS): after a run with a push, a tare set from outside (as
    the twin does on a gain change), a reset and a mode switch back and forth, every slot still
    is its attribute, so what a part writes the tick reads; a live gain change (a new
    controller) binds its own; a part that rebinds an array is caught."""
    from sim.config import apply_overrides, load_config
    from sim.kernels.control import W_FIELDS
    from sim.twin import Twin

    tw = Twin(apply_overrides(load_config(), {"vision.enabled": False}))
    c = tw.controller
    assert c.workspace_bound()
    tw.push("tool", [0.0, 20.0, 0.0], duration_s=0.2)
    tw.advance(600)
    c.tool.tare = np.arange(6.0)
    c.reset(tw.world.robot_state())
    c.mode = "impedance"
    tw.advance(50)
    c.mode = "adaptive"
    tw.advance(50)
    assert c.workspace_bound()
    offsets, off = {}, 0
    for _name, shape, attr in W_FIELDS:
        offsets[attr] = off
        off += math.prod(shape)
    assert off == c._W.size
    t0 = offsets["tool._tare"]
    np.testing.assert_array_equal(c._W[t0 : t0 + 6], np.arange(6.0))  # written in its slot
    tw.set_gains({"adaptive.guide_force_max": 0.5 * c.config.adaptive.guide_force_max})
    assert tw.controller is not c and tw.controller.workspace_bound()
    # the new controller scales its guiding against the reflexes' speed limits too
    np.testing.assert_array_equal(tw.controller.guide_dq_max, tw.reflexes.dq_max)
    tw.advance(50)
    assert tw.controller.workspace_bound()
    c.observer._y = np.zeros(7)  # rebound, not written: the tick would no longer see it
    assert not c.workspace_bound()
    d = tw.controller
    d.impedance._RRc = d.impedance._RRc.T  # its slot's start, but read in the wrong order
    assert not d.workspace_bound()
