"""sim.gains: the stable ranges, their derivation from the model, and the refusals."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim.config import CellConfig, apply_overrides, load_config
from sim.gains import LAMBDA_MIN, RANGES, GainRangeError, check_gains
from sim.twin import CommandError, Twin
from sim.world import Q_HOME, World


def test_the_paper_defaults_are_inside_every_range() -> None:
    cfg = CellConfig()
    check_gains(cfg.controller, cfg.planner.kf_S)


@pytest.mark.parametrize("key", sorted(RANGES))
def test_each_gain_above_its_range_is_refused_naming_it(key: str) -> None:
    _, hi, unit = RANGES[key]
    with pytest.raises(GainRangeError) as exc:
        apply_overrides(CellConfig(), {key: hi * 1.01 + 1e-9})
    assert exc.value.field == key and f"{hi:g}" in exc.value.allowed and unit in exc.value.allowed


@pytest.mark.parametrize("key", sorted(RANGES))
def test_each_gain_at_its_bound_is_accepted(key: str) -> None:
    lo, hi, _ = RANGES[key]
    if key.endswith(("K_trans", "K_rot", "kf3_scale", "kf4_scale")):  # the tool loop: small K_f
        apply_overrides(CellConfig(), {key: hi, "kf_z": 1e-5})
    else:
        apply_overrides(CellConfig(), {key: hi})
    if lo is not None:
        apply_overrides(CellConfig(), {key: lo})


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_non_finite_gains_are_refused(value: float) -> None:
    with pytest.raises(ValueError):
        apply_overrides(CellConfig(), {"controller.impedance.K_trans": value})


def test_the_tool_loop_bound_names_the_changed_gain() -> None:
    # K_d·K_f4 = 4000 · 0.003 = 12 > 5 (5 Hz filter): the change of K_trans is what broke it
    with pytest.raises(GainRangeError) as exc:
        apply_overrides(CellConfig(), {"K_d": 4000.0})
    assert exc.value.field == "controller.impedance.K_trans" and "K_f ≤ 0.00125" in str(exc.value)
    with pytest.raises(GainRangeError) as exc:
        apply_overrides(CellConfig(), {"kf_z": 0.0051})
    assert exc.value.field == "planner.kf_S.2"
    apply_overrides(CellConfig(), {"kf_z": 0.005})  # K_d·K_f = 5: the measured stable edge
    with pytest.raises(GainRangeError) as exc:
        apply_overrides(CellConfig(), {"controller.tool_filter_hz": 10.0})  # bound 2.5 < 3
    assert exc.value.field == "planner.kf_S.2"


def test_torque_limits_above_the_pandas_are_refused() -> None:
    with pytest.raises(GainRangeError) as exc:
        tau = [87, 87, 87, 87, 12, 13, 12]
        apply_overrides(CellConfig(), {"controller.impedance.tau_max": tau})
    assert exc.value.field == "controller.impedance.tau_max.5"


def test_the_twin_refuses_with_the_field_and_keeps_its_gains() -> None:
    tw = Twin(apply_overrides(load_config(), {"vision.enabled": False}))
    with pytest.raises(CommandError) as exc:
        tw.set_gains({"impedance.K_trans": 1e7})
    assert exc.value.field == "controller.impedance.K_trans"
    assert "≤ 5000 N/m" in str(exc.value)
    with pytest.raises(CommandError) as exc:
        tw.set_gains({"observer_gain": 999})
    assert exc.value.field == "controller.observer_gain"
    assert tw.config.controller.impedance.K_trans == 1000.0
    with pytest.raises(ValueError):
        Twin(CellConfig.model_validate({"controller": {"observer_gain": 900}}))


def test_the_effective_masses_behind_the_bounds_come_from_the_model() -> None:
    """LAMBDA_MIN: the smallest effective masses at X_C over postures around Q_HOME."""
    w = World()
    m, d = w.model, w.data
    rng = np.random.default_rng(0)
    trans, rot, joint = [], [], []
    for k in range(200):
        q = Q_HOME + (rng.uniform(-0.6, 0.6, 7) if k else 0.0)
        d.qpos[w.qs] = np.clip(q, w.q_min + 0.05, w.q_max - 0.05)
        mujoco.mj_forward(m, d)
        st = w.robot_state()
        Li = st.J_C @ np.linalg.solve(st.M, st.J_C.T)
        trans.append(1.0 / np.linalg.eigvalsh(Li[:3, :3]).max())
        rot.append(1.0 / np.linalg.eigvalsh(Li[3:, 3:]).max())
        joint.append(np.diag(st.M).min())
    assert min(trans) == pytest.approx(LAMBDA_MIN["trans"], rel=0.05)
    assert min(rot) == pytest.approx(LAMBDA_MIN["rot"], rel=0.05)
    assert min(joint) == pytest.approx(LAMBDA_MIN["joint"], rel=0.05)
    # and the bounds follow from them with ωT ≤ 0.2 (T = 1 ms)
    assert RANGES["controller.impedance.K_trans"][1] <= LAMBDA_MIN["trans"] * 200.0**2
    assert RANGES["controller.impedance.K_rot"][1] <= LAMBDA_MIN["rot"] * 200.0**2
    assert RANGES["controller.impedance.K_ns"][1] <= LAMBDA_MIN["joint"] * 200.0**2


def test_the_stiffest_accepted_impedance_holds_still_without_a_reflex() -> None:
    cfg = apply_overrides(
        load_config(),
        {"vision.enabled": False, "K_d": 5000.0, "K_rot": 300.0, "kf_z": 0.0},
    )
    tw = Twin(cfg)
    p0 = tw.world.pose(tw.world.site_C).p.copy()
    tw.advance(1500)
    assert tw.fault is None
    assert np.linalg.norm(tw.world.pose(tw.world.site_C).p - p0) < 1e-3
    assert np.abs(tw.world.data.qvel[tw.world.vs]).max() < 0.01
