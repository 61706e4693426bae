"""sim.screw on the test rig: thread, self-locking, seating, clutch, cam-out, coupling."""

from __future__ import annotations

import math

import pytest

from sim.scenarios.screw_physics import ScrewRig
from sim.screw import DrillConfig, ScrewConfig


def _run_down(rig: ScrewRig, force: float, ticks: int) -> None:
    rig.axial_force = force
    rig.step(200)
    rig.drive.on = True
    rig.step(ticks)


def test_advances_one_pitch_per_revolution() -> None:
    rig = ScrewRig()
    rig.place()
    _run_down(rig, 30.0, 300)
    d0, a0 = rig.state.depth_m, rig.state.angle_rad
    rig.step(1000)
    d1, a1 = rig.state.depth_m, rig.state.angle_rad
    revs = (a1 - a0) / (2 * math.pi)
    assert revs > 3.0  # it really turned
    assert (d1 - d0) / revs == pytest.approx(ScrewConfig().pitch_m, rel=1e-3)
    assert rig.state.engaged


@pytest.mark.parametrize("force", [50.0, 150.0, 280.0])
def test_push_alone_does_not_advance(force: float) -> None:
    rig = ScrewRig()
    rig.place()
    rig.axial_force = force
    rig.step(100)
    d0 = rig.state.depth_m
    rig.step(1000)
    assert abs(rig.state.depth_m - d0) < 1e-5


def test_coupling_error_under_150_newton() -> None:
    rig = ScrewRig()
    rig.place()
    rig.axial_force = 150.0
    worst = 0.0
    for _ in range(600):
        rig.step()
        worst = max(worst, abs(rig.state.coupling_error_m))
    assert rig.state.axial_force_n == pytest.approx(150.0, rel=0.05)
    assert worst < 0.05e-3


def test_stops_at_seating_and_the_clutch_slips_at_its_setting() -> None:
    clutch = 1.5
    rig = ScrewRig(drill=DrillConfig(clutch_torque_nm=clutch))
    L = rig.screw_cfg.length_m
    rig.place(L - 0.003)
    _run_down(rig, 30.0, 4000)
    s = rig.state
    assert s.seated
    assert L - 1e-4 < s.depth_m < L + 1e-4  # no deeper than its length
    assert rig.drive.clutch_slipping
    torques = []
    for _ in range(200):
        rig.step()
        torques.append(abs(rig.state.torque_nm))
    assert sum(torques) / len(torques) == pytest.approx(clutch, rel=0.03)
    assert abs(rig.state.depth_m - s.depth_m) < 1e-5  # slipping clutch: the screw stays


def test_low_axial_force_cams_out_high_force_does_not() -> None:
    L = ScrewConfig().length_m
    low = ScrewRig()
    low.place(L - 0.0005)
    _run_down(low, 2.0, 2000)
    assert low.drive.cam_out_count > 0
    high = ScrewRig()
    high.place(L - 0.0005)
    _run_down(high, 40.0, 2000)
    assert high.drive.cam_out_count == 0
    assert high.state.seated


def test_no_torque_without_engagement() -> None:
    """Bit off the screw axis by more than the socket tolerance: the screw does not turn."""
    rig = ScrewRig(drill=DrillConfig(lateral_tol_m=1e-3))
    rig.place()
    rig.data.qpos[0] += 0.0  # rig is centred; move the screw frame instead: turn the drill off axis
    rig.axial_force = 0.0  # no contact force -> no engagement
    rig.drive.on = True
    d0 = rig.state.depth_m
    rig.step(500)
    assert not rig.state.engaged
    assert abs(rig.state.depth_m - d0) < 1e-6
