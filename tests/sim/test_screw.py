"""sim.screw on the test rig: thread, self-locking, seating, clutch, cam-out, contact wrench.

Figures are measured from the simulation (positions of sites, contact forces, joint reactions),
never from the settings they are compared with.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim.scenarios.screw_physics import RigConfig, ScrewRig
from sim.screw import DrillConfig, ScrewConfig


def _run_down(rig: ScrewRig, force: float, ticks: int) -> None:
    rig.axial_force = force
    rig.step(200)
    rig.drive.on = True
    rig.step(ticks)


def test_advances_one_pitch_per_revolution_of_the_spindle() -> None:
    """Head-site displacement over spindle revolutions (drill encoder + depth gauge), not the
    thread's own joint coordinates."""
    rig = ScrewRig()
    rig.place()
    _run_down(rig, 30.0, 300)
    z0, a0 = rig.head_z(), rig.drive.spindle_angle(rig.data)
    rig.step(1000)
    z1, a1 = rig.head_z(), rig.drive.spindle_angle(rig.data)
    revs = (a1 - a0) / (2 * math.pi)
    assert revs > 3.0  # it really turned
    assert (z0 - z1) / revs == pytest.approx(1.0e-3, rel=2e-3)  # M6 coarse: 1.0 mm
    assert rig.state.engaged


@pytest.mark.parametrize("force", [50.0, 150.0, 280.0])
def test_push_alone_does_not_advance(force: float) -> None:
    rig = ScrewRig()
    rig.place()
    rig.axial_force = force
    rig.step(100)
    z0 = rig.head_z()
    rig.step(1000)
    assert abs(rig.head_z() - z0) < 1e-5


def test_coupling_error_under_150_newton() -> None:
    rig = ScrewRig()
    rig.place()
    rig.axial_force = 150.0
    worst = 0.0
    for _ in range(600):
        rig.step()
        worst = max(worst, abs(rig.state.coupling_error_m))
    assert worst < 0.05e-3


def _bit_contacts_abs_axial(rig: ScrewRig) -> float:
    """What the old model summed: |f . z| per bit-screw contact."""
    d, m = rig.data, rig.model
    f6 = np.zeros(6)
    z = d.site_xmat[rig.drive.screws[0].head_site].reshape(3, 3)[:, 2]
    total = 0.0
    for i in range(d.ncon):
        c = d.contact[i]
        if rig.bit_geom not in (c.geom1, c.geom2):
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        total += abs(float((c.frame.reshape(3, 3).T @ f6[:3]) @ z))
    return total


def test_net_axial_force_matches_the_joint_reaction_static_and_running() -> None:
    """The net signed axial force from the contacts equals the one inferred from the screw's
    joint equation (thread equality + seating limit + inertia): pushing with the drill off, and
    during run-down with the bit pressed into a wall of the socket."""
    rig = ScrewRig()
    rig.place()
    rig.axial_force = 150.0
    rig.step(300)
    for _ in range(50):
        rig.step()
        a = rig.state.axial_force_n
        assert a == pytest.approx(rig.drive.joint_reaction_axial(rig.data, 0), rel=1e-4)
        assert a == pytest.approx(150.0, rel=0.01)  # the push the rig applies

    # bit off-axis against the rim: several contacts, one of them on a wall
    rig = ScrewRig(rig=RigConfig(lateral_offset_mm=1.5))
    rig.place(clearance_m=1e-3)
    _run_down(rig, 30.0, 600)
    multi = 0
    for _ in range(400):
        rig.step()
        a = rig.state.axial_force_n
        r = rig.drive.joint_reaction_axial(rig.data, 0)
        assert a == pytest.approx(r, rel=1e-3, abs=1e-3)
        if rig.data.ncon > 1:
            multi += 1
    assert multi > 0  # the check ran with rim contacts too
    assert rig.state.axial_force_n == pytest.approx(30.0, rel=0.1)
    # the compiled pass writes the table's wrench rows, which the slots view
    assert all(sl.wrench.base is rig.drive.table.wrench for sl in rig.drive.screws)
    assert np.abs(rig.drive.screws[0].wrench).max() > 1.0  # (the bit pushes: non-zero)


def test_net_axial_is_not_a_sum_of_magnitudes() -> None:
    """With friction on the socket contacts (condim 3, as the model had), a bit tilted 8 deg
    (beyond the engagement tolerance) pressed into the socket bears on the floor and the rim
    with friction both ways along the axis: summing |f . z| over the contacts over-counts, the
    net signed force still equals the joint reaction."""
    rig = ScrewRig(rig=RigConfig(lateral_offset_mm=0.3, angle_deg=8.0))
    for g in (rig.bit_geom, *rig.drive.screws[0].geoms):
        rig.model.geom_condim[g] = 3
    rig.place(clearance_m=1e-3)
    _run_down(rig, 30.0, 900)
    worst_ratio = 0.0
    for _ in range(300):
        rig.step()
        net = rig.state.axial_force_n
        assert net == pytest.approx(rig.drive.joint_reaction_axial(rig.data, 0), rel=1e-3, abs=1e-3)
        if net > 1.0:
            worst_ratio = max(worst_ratio, _bit_contacts_abs_axial(rig) / net)
    assert worst_ratio > 1.2  # the old sum would have been this far off


def test_seats_from_slip_or_stall_and_the_clutch_limits_the_transmitted_torque() -> None:
    clutch = 1.5
    rig = ScrewRig(drill=DrillConfig(clutch_torque_nm=clutch))
    L = rig.screw_cfg.length_m
    rig.place(L - 0.003)
    seat_head = rig.head_z() - 0.003
    _run_down(rig, 30.0, 4000)
    assert rig.state.seated
    assert abs(rig.head_z() - seat_head) < 2e-4  # the head stops at its seat (measured)
    torques = []
    for _ in range(200):
        rig.step()
        torques.append(abs(rig.state.torque_nm))
    # the torque the bit transmits to the seated screw, the clutch slipping
    assert sum(torques) / len(torques) == pytest.approx(clutch, rel=0.03)
    z = rig.head_z()
    rig.step(200)
    assert abs(rig.head_z() - z) < 1e-5  # slipping clutch: the screw stays


def test_hex_cams_out_only_when_shallow_and_lightly_pushed() -> None:
    L = ScrewConfig().length_m
    shallow = ScrewConfig(socket_depth_m=1.2e-3)

    def trial(screw: ScrewConfig, force: float) -> ScrewRig:
        rig = ScrewRig(screw)
        rig.place(L - 0.0005, clearance_m=1e-3)
        _run_down(rig, force, 2000)
        return rig

    low = trial(shallow, 2.0)
    assert low.drive.cam_out_count > 0
    assert {c.cause for c in low.drive.cam_outs} == {"shallow"}
    high = trial(shallow, 40.0)
    assert high.drive.cam_out_count == 0
    assert high.state.seated
    full = trial(ScrewConfig(), 2.0)  # fully inserted hex: flanks parallel, no cam-out
    assert full.drive.cam_out_count == 0
    assert full.state.seated


def test_no_torque_without_contact_force() -> None:
    """Bit above the head, no push: no engagement, the screw does not turn."""
    rig = ScrewRig()
    rig.place(clearance_m=2e-3)
    rig.axial_force = -rig.weight  # hold the carriage up
    rig.drive.on = True
    z0 = rig.head_z()
    rig.step(500)
    assert not rig.state.engaged
    assert abs(rig.head_z() - z0) < 1e-6


@pytest.mark.parametrize(
    ("offset_mm", "stiffness", "expected"),
    [(0.3, 1000.0, "engaged"), (0.8, 1000.0, "engaged"), (0.8, 1e6, "refused")],
)
def test_lateral_offset_engages_or_refuses_never_wedges(
    offset_mm: float, stiffness: float, expected: str
) -> None:
    """Compliant holder (the arm's 1000 N/m): the rim guides the bit in. Held stiff at 0.8 mm
    (more than the 0.4 mm clearance): the bit stays on the rim and no torque is transmitted."""
    from sim.scenarios.screw_physics import _engagement_trial

    rc = RigConfig(lateral_offset_mm=offset_mm, lateral_stiffness_n_per_m=stiffness)
    res = _engagement_trial(ScrewConfig(), DrillConfig(), rc)
    assert res["engagement"] == expected
    assert res["engage_peak_axial_n"] < 1.5 * rc.rundown_force_n
    assert res["engage_peak_torque_nm"] < DrillConfig().clutch_torque_nm


def test_rundown_keeps_contact_with_the_socket_floor() -> None:
    for rc in (RigConfig(), RigConfig(angle_deg=3.0), RigConfig(lateral_offset_mm=0.3)):
        rig = ScrewRig(rig=rc)
        rig.place()
        _run_down(rig, 30.0, 200)
        losses, forces = 0, []
        for _ in range(2000):
            rig.step()
            losses += not rig.drive.screws[0].in_contact
            forces.append(rig.state.axial_force_n)
        assert losses == 0, rc
        assert np.std(forces) < 2.0, rc  # no chatter: the push comes through steadily


def test_impact_at_arm_speed_does_not_tunnel() -> None:
    """2 m/s onto a seated screw under 300 N (the rig's 1 kHz tick): the bit's lowest point goes
    at most 0.5 mm below the nominal socket floor (bit into head + head into plate; 4.58 mm before
    the impact substeps, 0.458 mm measured), the impact was a real one (a spike of kN within the
    substeps) and the substeps ran only around it."""
    from sim.scenarios.screw_physics import _impact_trial

    res = _impact_trial(ScrewConfig(), DrillConfig(), RigConfig())
    assert res["tunnel_depth_mm"] <= 0.5
    assert res["tunnel_head_into_plate_mm"] < 0.05  # the seat held too
    assert res["impact_rest_depth_mm"] < 0.4  # resting under 300 N: the contact's compliance
    assert res["impact_peak_axial_substep_n"] > 5000.0  # 1.4 kg stopped from 2 m/s in < 1 ms
    assert 1 <= res["impact_substep_ticks"] <= 5


def test_impact_tunnels_without_the_substeps() -> None:
    """The same impact with the substeps never triggered: the 1 kHz contact detection lag and
    the 5 ms contact let the bit sink millimetres (what the substeps remove)."""
    rig = ScrewRig()
    rig.drive.impact.trigger = math.inf
    L = rig.screw_cfg.length_m
    rig.place(L, clearance_m=2e-3)
    floor = rig.head_z() - rig.screw_cfg.socket_depth_m
    rig.axial_force = 300.0
    rig.data.qvel[rig.rig_v] = -2.0
    deepest = math.inf
    for _ in range(50):
        rig.step()
        deepest = min(deepest, rig.tip_low_z())
    assert (floor - deepest) > 3e-3
    assert rig.drive.impact.ticks == 0


def test_slow_work_never_substeps_and_keeps_the_soft_contact() -> None:
    """A run-down under 30 N and a bit arriving at 7 cm/s (the S2 stroke's speed cap is
    5 cm/s): no substeps (the adaptive loop keeps the 5 ms contact); after an impact the soft
    contacts and seat limit are back."""
    rig = ScrewRig()
    m = rig.model
    soft = (m.geom_solref[rig.bit_geom].copy(), m.jnt_solref.copy())
    rig.place()  # the bit starts 0.4 mm above the floor: it lands at 13 cm/s (substeps)
    rig.axial_force = 30.0
    rig.step(200)
    landed = rig.drive.impact.ticks
    rig.drive.on = True
    rig.step(1500)
    assert rig.state.depth_m > 5e-3  # it ran down
    rig2 = ScrewRig()
    rig2.place(clearance_m=1e-3)
    rig2.axial_force = 2.0
    rig2.data.qvel[rig2.rig_v] = -0.05  # + 2 N over 1 mm: 7 cm/s at the head
    rig2.step(500)
    assert rig.drive.impact.ticks == landed and rig2.drive.impact.ticks == 0
    assert rig2.state.axial_force_n == pytest.approx(2.0, rel=0.05)  # it did arrive
    rig3 = ScrewRig()
    rig3.place(rig3.screw_cfg.length_m, clearance_m=2e-3)
    rig3.axial_force = 300.0
    rig3.data.qvel[rig3.rig_v] = -2.0
    rig3.step(50)
    assert rig3.drive.impact.ticks > 0 and not rig3.drive.impact.stiff
    assert np.array_equal(rig3.model.geom_solref[rig3.bit_geom], soft[0])
    assert np.array_equal(rig3.model.jnt_solref, soft[1])


def test_the_housing_feels_the_torque_the_bit_transmits() -> None:
    """The hex lock is a joint-space constraint; its reaction must still reach the drill housing
    (and so the F/T sensor and the arm), as the screw's resistance does on a real drill: the
    torque the carriage passes into the drill subtree about the axis equals the torque the bit
    transmits to the screw."""
    rig = ScrewRig()
    rig.place()
    _run_down(rig, 30.0, 800)
    m, d = rig.model, rig.data
    drill = m.body("drill").id
    seen = []
    for _ in range(200):
        rig.step()
        mujoco.mj_rnePostConstraint(m, d)
        seen.append((float(d.cfrc_int[drill][2]), rig.state.torque_nm))
    arr = np.array(seen)
    assert arr[:, 1].mean() > 0.1  # running down: the rundown torque
    assert np.abs(arr[:, 0]).mean() == pytest.approx(arr[:, 1].mean(), rel=0.05)


def test_the_clutch_slips_the_motor_keeps_turning() -> None:
    """Seated: the spindle (bit) stands still with the screw while the drive train behind the
    clutch keeps turning: the slip is measured between the two, the torque is the clutch's."""
    rig = ScrewRig()
    L = rig.screw_cfg.length_m
    rig.place(L - 0.001)
    _run_down(rig, 30.0, 1500)
    assert rig.state.seated and rig.drive.clutch_slipping
    d = rig.data
    assert abs(rig.drive.spindle_speed(d)) < 0.05  # the bit: stopped with the screw
    assert d.qvel[rig.drive.rotor_v] > 5.0  # the motor side: still turning [rad/s]
    assert rig.state.torque_nm == pytest.approx(DrillConfig().clutch_torque_nm, rel=0.02)


def _table_matches_mujoco(rig: ScrewRig) -> None:
    """The drive's table (what its kernels write and its slots view) agrees with MuJoCo: a hex
    lock's equality is active exactly where the screw is engaged, and a screw that is not
    placed is not engaged and carries no force."""
    t = rig.drive.table
    for k, s in enumerate(rig.drive.screws):
        assert bool(rig.data.eq_active[s.eq]) == bool(t.engaged[k])
        if not s.placed:
            assert not s.engaged and (t.torque[k], t.clamp[k], t.axial[k]) == (0.0, 0.0, 0.0)


def test_a_screw_driven_seated_removed_and_placed_again_starts_from_no_force() -> None:
    """Through engagement, run-down, seating (clamp force) and clutch slip the drive's table
    agrees with MuJoCo's hex-lock equalities; removed and placed again, the screw carries no
    force over (torque, clamp, axial 0; its thread friction back to the run-down torque after a
    step)."""
    rig = ScrewRig()
    rig.place()
    _run_down(rig, 30.0, 0)
    s = rig.drive.screws[0]
    clamped = 0
    for _ in range(3300):
        rig.step()
        _table_matches_mujoco(rig)
        clamped += s.clamp > 0.0
    assert s.engaged and rig.state.seated and rig.drive.clutch_slipping
    assert clamped > 200 and s.clamp > 100.0 and s.torque > 1.0  # seated, clamped, slipping
    assert np.abs(rig.drive.wrench.housing_torque).max() > 1.0  # the lock's reaction
    rig.drive.on = False
    rig.drive.remove(rig.data, 0)
    assert not rig.drive.wrench.housing_torque.any()  # no screw left: nothing on the housing
    assert math.isnan(s.lateral)  # the bit's last offset is not kept on a removed screw
    _table_matches_mujoco(rig)
    rig.place()
    assert (s.torque, s.clamp, s.axial, s.engaged) == (0.0, 0.0, 0.0, False)
    assert math.isnan(s.lateral)  # computed when asked until the bit is next looked at
    _table_matches_mujoco(rig)
    rig.axial_force = 0.0
    rig.step()
    _table_matches_mujoco(rig)
    fl = rig.model.dof_frictionloss[s.turn_v]
    assert fl == pytest.approx(ScrewConfig().rundown_torque_nm, abs=1e-12)  # no seat term


def test_a_screw_let_go_mid_run_down_reads_no_torque() -> None:
    """Half-way down (the lock transmitting the run-down torque, no clamp yet), drill off and
    the bit pulled back: the lock lets go and the screw's torque reads 0 again (a slot is
    written back when its force vanishes, not only while it has one)."""
    rig = ScrewRig()
    rig.place()
    _run_down(rig, 30.0, 1000)
    s = rig.drive.screws[0]
    assert s.engaged and s.torque > 0.1 and s.clamp == 0.0
    rig.drive.on = False
    rig.axial_force = -20.0
    rig.step(300)
    _table_matches_mujoco(rig)
    assert not s.engaged and (s.torque, s.clamp, s.axial) == (0.0, 0.0, 0.0)
