"""The compiled kernels (sim.kernels) against independent references: MuJoCo's own rotation
functions, scipy's rotations, plain numpy formulas written here, and the edge cases a tick can
meet (NaN, a reading at the sensor's range, a full contact buffer)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.kernels.cell import ft_sample, geom_pair_contacts
from sim.kernels.control import (
    guide_scale,
    impedance_torque,
    lowpass,
    mat2quat,
    observer_step,
    quat2rotvec,
    rotvec2mat,
)
from sim.kernels.safety import clip_torque, joint_limit_torque, point_speeds
from sim.kernels.screw import (
    add_contact_wrench,
    bit_screw_wrenches,
    heads_along,
    screw_measure,
    screw_rows,
    thread_friction,
)


def _rotations(n: int, seed: int = 3) -> list[np.ndarray]:
    """Random rotations plus the ones that take each branch of Shepperd's method: near-π turns
    about x, y and z (trace < 0, a diagonal element largest) and the identity."""
    rs = list(Rotation.random(n, random_state=seed).as_matrix())
    for axis in np.eye(3):
        rs.append(Rotation.from_rotvec(axis * (math.pi - 1e-3)).as_matrix())
        rs.append(Rotation.from_rotvec(axis * math.pi).as_matrix())
    rs.append(np.eye(3))
    return [np.ascontiguousarray(R) for R in rs]


def test_mat2quat_is_mujocos() -> None:
    for R in _rotations(200):
        q_ref = np.empty(4)
        mujoco.mju_mat2Quat(q_ref, R.ravel())
        q = np.empty(4)
        mat2quat(R, q)
        np.testing.assert_allclose(q, q_ref, atol=1e-14)


def test_quat2rotvec_is_mujocos_short_way_round() -> None:
    rng = np.random.default_rng(5)
    quats = list(rng.normal(size=(200, 4)))
    quats += [np.array([1.0, 0.0, 0.0, 0.0]), np.array([-0.1, 0.0, 0.0, 0.995])]
    for q in quats:
        q = q / np.linalg.norm(q)
        ref = np.empty(3)
        mujoco.mju_quat2Vel(ref, q, 1.0)
        out = np.empty(3)
        quat2rotvec(q, out)
        np.testing.assert_allclose(out, ref, atol=1e-14)
        assert np.linalg.norm(out) <= math.pi + 1e-12


def test_rotvec2mat_is_the_exponential_map() -> None:
    rng = np.random.default_rng(7)
    for phi in [*rng.normal(size=(100, 3)), np.zeros(3), np.array([0.0, 0.0, 1e-9])]:
        R, q = np.empty((3, 3)), np.empty(4)
        rotvec2mat(phi[0], phi[1], phi[2], q, R)
        np.testing.assert_allclose(R, Rotation.from_rotvec(phi).as_matrix(), atol=1e-13)


def test_observer_step_is_the_recursion() -> None:
    """y_k = M_{k−1}(q̇_k − q̇_{k−1}) + (1 − K_O dt) y_{k−1} − dt (τ_J − bias), then the
    previous M and q̇ are the current ones."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(7, 7))
    M_prev, M = A @ A.T + np.eye(7), A.T @ A + np.eye(7)
    dq_prev, dq, tau, bias, y = (rng.normal(size=7) for _ in range(5))
    c, dt = np.full(7, 1.0 - 100.0 * 1e-3), 1e-3
    ref = M_prev @ (dq - dq_prev) + c * y - dt * (tau - bias)
    observer_step(y, M_prev, dq_prev, tau, M, dq, bias, c, dt)
    np.testing.assert_allclose(y, ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(M_prev, M)
    np.testing.assert_array_equal(dq_prev, dq)


def test_lowpass_steps_towards_the_input() -> None:
    y = np.array([0.0, 1.0, 10.0])
    lowpass(y, np.array([1.0, 1.0, 0.0]), np.array([0.5, 0.1, 1.0]))
    np.testing.assert_allclose(y, [0.5, 1.0, 0.0])


def _impedance_args(tau_in_bias: float) -> dict[str, np.ndarray | float]:
    n = 7
    return {
        "R": np.eye(3), "p": np.zeros(3), "v": np.zeros(6), "R_c": np.eye(3),
        "p_c": np.array([0.01, 0.0, 0.0]), "v_c": np.zeros(6),
        "KDn": np.hstack((-np.diag([1000.0] * 3 + [30.0] * 3), -np.eye(6))),
        "eev": np.zeros(12), "RRc": np.zeros((3, 3)), "qerr": np.zeros(4), "lag": np.zeros(6),
        "F": np.zeros(6), "q_ns": np.zeros(n), "q": np.zeros(n), "dq": np.zeros(n),
        "J": np.vstack(np.eye(6, n)), "B": np.zeros((6 + 2 * n, n)),
        "bias": np.full(n, tau_in_bias), "g": np.zeros(n), "u_last": np.zeros(n),
        "dtau": 1.0, "tau_max": np.full(n, 87.0), "tau": np.zeros(n),
    }  # fmt: skip


def test_impedance_torque_rate_limits_and_keeps_nan() -> None:
    a = _impedance_args(0.0)
    impedance_torque(*a.values())
    # F = −K e = +10 N along x (command 1 cm ahead): τ = J_Cᵀ F, rate limited to 1 N·m a tick
    assert a["tau"][0] == pytest.approx(1.0)  # type: ignore[index]
    np.testing.assert_allclose(a["lag"], [0.01, 0, 0, 0, 0, 0])
    a = _impedance_args(math.nan)
    impedance_torque(*a.values())
    assert np.isnan(a["tau"]).all()  # type: ignore[call-overload]


def test_clip_torque_keeps_nan_and_clips() -> None:
    out = np.empty(3)
    clip_torque(np.array([100.0, -100.0, math.nan]), np.array([87.0, 12.0, 12.0]), out)
    assert out[0] == 87.0 and out[1] == -12.0 and math.isnan(out[2])


def test_ft_sample_flags_a_reading_at_its_range() -> None:
    r = np.array([290.0, 290.0, 580.0, 10.0, 10.0, 10.0])
    y = np.empty(6)
    w = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert not ft_sample(w, np.zeros(6), np.zeros(6), r, y)
    np.testing.assert_array_equal(y, w)
    w[2] = 579.0
    assert ft_sample(w, np.zeros(6), np.array([0, 0, 1.0, 0, 0, 0]), r, y)  # exactly at range
    assert y[2] == 580.0
    w[2] = 1e4
    assert ft_sample(w, np.zeros(6), np.zeros(6), r, y) and y[2] == 580.0


def test_heads_along_is_the_height_over_each_head() -> None:
    rng = np.random.default_rng(2)
    xpos = rng.normal(size=(5, 3))
    xmat = np.stack([Rotation.random(random_state=i).as_matrix().ravel() for i in range(5)])
    tip = rng.normal(size=3)
    heads = np.array([4, 1], dtype=np.int64)
    along = np.empty(2)
    low = heads_along(tip, xpos, xmat, heads, along)
    assert low == along.min()
    assert heads_along(tip, xpos, xmat, np.zeros(0, dtype=np.int64), along) == math.inf
    for j, h in enumerate(heads):
        z = xmat[h].reshape(3, 3)[:, 2]
        assert along[j] == pytest.approx(float((tip - xpos[h]) @ z), abs=1e-14)


def test_bit_screw_wrenches_reads_the_rows_in_both_orders() -> None:
    """The bit (geom 7) on screw 0 (geom 11) and screw 1 (geom 12): each contact's force comes
    from its efc_force rows (as many as its dim; none without a row), signed by which geom is
    the screw, summed per screw with its moment about the head; the screws come out in the
    order first met, only those; the other contacts are skipped."""
    bit = 7
    screw_of_geom = np.full(20, -1, dtype=np.int64)
    screw_of_geom[[11, 12]] = [0, 1]
    g1 = np.array([bit, 3, 12, bit, 5], dtype=np.int32)
    g2 = np.array([11, bit, bit, 11, 6], dtype=np.int32)
    efc_address = np.array([0, 3, 4, -1, 5], dtype=np.int32)
    dim = np.array([3, 1, 1, 3, 1], dtype=np.int32)
    efc_force = np.array([2.0, 0.5, -1.0, 99.0, 4.0, 99.0])
    frame = np.tile(np.eye(3).ravel(), (5, 1))  # rows: normal, tangents = world axes
    pos = np.array([[0.0, 0.0, 0.01], [9, 9, 9], [0.002, 0.0, 0.0], [9, 9, 9], [9, 9, 9]])
    site_xpos = np.zeros((3, 3))
    head_sites = np.array([1, 2], dtype=np.int64)
    wrench = np.zeros((3, 6))  # a third screw, never touched
    in_contact = np.zeros(3, dtype=np.bool_)
    touched = np.full(3, -1, dtype=np.int64)
    n = bit_screw_wrenches(
        g1, g2, efc_address, dim, efc_force, frame, pos, site_xpos, bit, screw_of_geom,
        head_sites, np.zeros(6), wrench, in_contact, touched,
    )  # fmt: skip
    assert n == 2 and touched[:2].tolist() == [0, 1]
    # screw 0: (2, 0.5, -1) at 1 cm above its head (the row-less contact adds nothing)
    np.testing.assert_allclose(wrench[0], [2.0, 0.5, -1.0, -0.005, 0.02, 0.0], atol=1e-15)
    # screw 1 is geom1: the force the bit exerts on it is the opposite of the row's
    np.testing.assert_allclose(wrench[1], [-4.0, 0.0, 0.0, 0.0, 0.0, 0.0], atol=1e-15)
    assert in_contact[:2].tolist() == [True, True] and not in_contact[2]
    assert (wrench[2] == 0.0).all()


def test_geom_pair_contacts_is_the_masked_search_and_counts_past_a_full_buffer() -> None:
    """Against numpy's masks (what robot_on_cell did before): the contacts of a robot geom with
    a cell geom in either order, ascending; none within a class; a short buffer still gets the
    full count (the caller grows it and scans again)."""
    rng = np.random.default_rng(5)
    robot = np.zeros(30, dtype=bool)
    robot[:10] = True
    cell = np.zeros(30, dtype=bool)
    cell[10:25] = True  # 25-29: neither (the screws)
    for _ in range(20):
        pairs = rng.integers(0, 30, size=(rng.integers(0, 40), 2))
        contacts = np.zeros(len(pairs), dtype=[("g1", np.int32), ("g2", np.int32)])
        contacts["g1"], contacts["g2"] = pairs[:, 0], pairs[:, 1]
        g1, g2 = contacts["g1"], contacts["g2"]  # strided, like MuJoCo's contact fields
        want = np.flatnonzero((robot[g1] & cell[g2]) | (robot[g2] & cell[g1]))
        idx = np.zeros(64, dtype=np.int64)
        n = geom_pair_contacts(g1, g2, robot, cell, idx)
        assert idx[:n].tolist() == want.tolist()
        short = np.zeros(2, dtype=np.int64)
        assert geom_pair_contacts(g1, g2, robot, cell, short) == len(want)
        assert short[: len(want)].tolist() == want[:2].tolist()


def test_add_contact_wrench_rotates_signs_and_takes_the_moment() -> None:
    frame = Rotation.from_euler("z", 30, degrees=True).as_matrix()  # rows: normal, tangents
    f6 = np.array([2.0, 0.5, -1.0, 0, 0, 0])
    pos, head = np.array([0.1, 0.2, 0.3]), np.array([0.1, 0.2, 0.25])
    w = np.zeros(6)
    add_contact_wrench(f6, frame.ravel(), pos, head, False, w)
    f = frame.T @ f6[:3]
    np.testing.assert_allclose(w, np.r_[f, np.cross(pos - head, f)], atol=1e-15)
    add_contact_wrench(f6, frame.ravel(), pos, head, True, w)  # the screw is geom1: opposite
    np.testing.assert_allclose(w, 0.0, atol=1e-15)


def test_point_speeds() -> None:
    J = np.zeros((6, 7))
    J[0, 0], J[1, 1] = 1.0, 2.0
    vc, ve = point_speeds(J, np.array([3.0, 2.0, 0, 0, 0, 0, 0]), np.array([0, 0, 0.5, 9, 9, 9]))
    assert vc == pytest.approx(0.5) and ve == pytest.approx(5.0)


def test_guide_scale_and_soft_limits() -> None:
    dq_max = np.full(7, 2.0)
    assert guide_scale(np.full(7, 0.9), dq_max, 0.5, 0.9) == 1.0
    assert guide_scale(np.r_[1.4, np.zeros(6)], dq_max, 0.5, 0.9) == pytest.approx(0.5)
    assert guide_scale(np.r_[-2.0, np.zeros(6)], dq_max, 0.5, 0.9) == 0.0
    q_min, q_max = np.full(7, -1.0), np.full(7, 1.0)
    tau = np.full(7, 99.0)
    assert not joint_limit_torque(np.zeros(7), np.zeros(7), q_min, q_max, 0.1, 40.0, 4.0, tau)
    assert (tau == 99.0).all()  # untouched when no joint is inside a zone
    q = np.r_[0.95, -0.98, np.zeros(5)]
    dq = np.r_[0.5, 0.5, np.zeros(5)]  # joint 1 moving into its upper zone, joint 2 out of its
    assert joint_limit_torque(q, dq, q_min, q_max, 0.1, 40.0, 4.0, tau)
    assert tau[0] == pytest.approx(-40.0 * 0.05 - 4.0 * 0.5)
    assert tau[1] == pytest.approx(40.0 * 0.08)  # moving away: spring only
    assert (tau[2:] == 0.0).all()


def test_a_nan_is_never_read_as_a_safe_value() -> None:
    """NaN propagates (or reads as the worst case): guiding stops, the soft-limit torque is
    NaN (the reflexes report it), a NaN height counts as the lowest head."""
    dq = np.r_[math.nan, np.zeros(6)]
    assert guide_scale(dq, np.full(7, 2.0), 0.5, 0.9) == 0.0
    tau = np.zeros(7)
    q = np.r_[math.nan, np.zeros(6)]
    lim = np.full(7, 1.0)
    assert joint_limit_torque(q, np.zeros(7), -lim, lim, 0.1, 40.0, 4.0, tau)
    assert math.isnan(tau[0])
    xpos = np.zeros((2, 3))
    xmat = np.tile(np.eye(3).ravel(), (2, 1))
    along = np.empty(2)
    tip = np.array([0.0, 0.0, math.nan])
    assert math.isnan(heads_along(tip, xpos, xmat, np.array([0, 1], dtype=np.int64), along))


def test_thread_friction_sets_the_placed_and_visits_the_near_or_engaged() -> None:
    """Screws 0-4: placed far (push 20 N), unplaced, placed engaged far (pulled: −5 N), placed
    near (seated: clamp 900 N), placed with a NaN height (looked at: NaN is not far)."""
    placed = np.array([True, False, True, True, True])
    engaged = np.array([False, False, True, False, False])
    axial = np.array([20.0, 7.0, -5.0, 0.0, 1.0])
    clamp = np.array([0.0, 0.0, 0.0, 900.0, 0.0])
    along = np.array([0.5, 0.0, 0.5, 0.001, math.nan])
    turn_v = np.array([9, 7, 5, 3, 1], dtype=np.int64)
    fl = np.full(10, -1.0)
    visit = np.full(5, -1, dtype=np.int64)
    n = thread_friction(turn_v, placed, engaged, axial, clamp, along, 0.01, 0.2, 0.002, 0.001,
                        fl, visit)  # fmt: skip
    assert visit[:n].tolist() == [2, 3, 4]
    assert fl[9] == 0.2 + 0.002 * 20.0  # the push loads the flanks
    assert fl[7] == -1.0  # unplaced: untouched
    assert fl[5] == 0.2  # a pull does not
    assert fl[3] == 0.2 + 0.001 * 900.0  # the seated head's clamp force
    assert fl[1] == 0.2 + 0.002 * 1.0


def test_screw_rows_reads_the_locks_and_the_seats() -> None:
    """Rows: screw 1's hex-lock equality (f = −0.8: 0.8 N m tightening), screw 2's seat limit
    (f = 300 N), a contact row (ignored); screw 0 placed with no row, screw 3 unplaced. The
    housing gets the lock's Σf along the spindle's z (world y here); none once no lock holds."""
    eq, lim, con = 3, 5, 7
    efc_type = np.array([eq, con, lim], dtype=np.int32)
    efc_id = np.array([1, 0, 2], dtype=np.int32)
    efc_force = np.array([-0.8, 50.0, -300.0])
    screw_of_eq = np.array([-1, 1], dtype=np.int64)
    screw_of_jnt = np.array([-1, -1, 2], dtype=np.int64)
    engaged = np.array([False, True, False, False])
    placed = np.array([True, True, True, False])
    depth_q = np.array([0, 1, 2, 3], dtype=np.int64)
    qpos = np.array([0.005, 0.005, 0.0119, 0.0])  # screw 2 near its range's end (0.012)
    torque, clamp = np.full(4, 9.0), np.full(4, 9.0)
    xmat = np.zeros((1, 9))
    xmat[0, [2, 5, 8]] = [0.0, 1.0, 0.0]
    housing = np.full(3, 9.0)
    peak, held = screw_rows(
        efc_type, efc_id, efc_force, eq, lim, screw_of_eq, screw_of_jnt, engaged, placed,
        depth_q, qpos, 0.0001, 0.0118, torque, clamp, xmat, 0, housing,
    )  # fmt: skip
    assert (peak, held) == (0.8, True) and housing.tolist() == [0.0, -0.8, 0.0]
    assert torque[:3].tolist() == [0.0, 0.8, 0.0] and clamp[:3].tolist() == [0.0, 0.0, 300.0]
    assert torque[3] == clamp[3] == 9.0  # unplaced: left alone
    engaged[1] = False  # let go: its row no longer counts, nothing on the housing
    peak, held = screw_rows(
        efc_type, efc_id, efc_force, eq, lim, screw_of_eq, screw_of_jnt, engaged, placed,
        depth_q, qpos, 0.0001, 0.0118, torque, clamp, xmat, 0, housing,
    )  # fmt: skip
    assert (peak, held) == (0.0, False) and torque[1] == 0.0 and not housing.any()
    assert not np.signbit(housing).any()


def test_screw_measure_clears_the_last_touched_and_reads_the_new_step() -> None:
    """Screw 1 was touched last step (its wrench, contact flag, axial force are cleared); now
    the bit presses screw 0 with 30 N into its hole (−z of its head site) and touches screw 2
    with no force (axial +0, not −0); screw 0's hex lock transmits 0.5 N m (f = −0.5 on its
    equality row), so the housing gets Σf along the spindle's z (here world x)."""
    bit, eq_t, lim_t = 7, 3, 5
    screw_of_geom = np.full(20, -1, dtype=np.int64)
    screw_of_geom[[11, 12, 13]] = [0, 1, 2]
    g1 = np.array([bit, 13], dtype=np.int32)
    g2 = np.array([11, bit], dtype=np.int32)
    adr, dim = np.array([0, 3], dtype=np.int32), np.array([3, 1], dtype=np.int32)
    frame = np.tile([0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], (2, 1))  # normal: −z
    pos = np.zeros((2, 3))
    efc_type = np.array([4, 4, 4, 4, eq_t], dtype=np.int32)  # 4: contact rows (not read)
    efc_id = np.array([0, 0, 0, 1, 0], dtype=np.int32)
    efc_force = np.array([30.0, 0.0, 0.0, 0.0, -0.5])  # 30 N along the normal onto screw 0
    site_xpos, site_xmat = np.zeros((3, 3)), np.tile(np.eye(3).ravel(), (3, 1))  # z_out = +z
    xmat = np.zeros((2, 9))
    xmat[1, [2, 5, 8]] = [1.0, 0.0, 0.0]  # the spindle body's z axis = world x
    placed, engaged = np.ones(3, dtype=np.bool_), np.array([True, False, False])
    in_contact = np.array([False, True, False])
    torque, axial, clamp = np.zeros(3), np.array([0.0, 7.0, 0.0]), np.zeros(3)
    wrench = np.zeros((3, 6))
    wrench[1] = 5.0
    touched = np.array([1, 0, 0], dtype=np.int64)
    housing = np.zeros(3)
    n, peak, held = screw_measure(
        g1, g2, adr, dim, frame, pos, efc_type, efc_id, efc_force, site_xpos, site_xmat, xmat,
        np.zeros(3), bit, 1, screw_of_geom, np.array([0]), np.full(3, -1), np.arange(3),
        np.arange(3), eq_t, lim_t, -1.0, 1.0, placed, engaged, in_contact, torque, axial, clamp,
        wrench, touched, 1, np.zeros(6), housing, True,
    )  # fmt: skip
    assert n == 2 and touched[:2].tolist() == [0, 2]
    assert (wrench[1] == 0.0).all() and not in_contact[1] and axial[1] == 0.0  # cleared
    assert wrench[0, :3].tolist() == [0.0, 0.0, -30.0] and in_contact[0] is np.True_
    assert axial[0] == 30.0  # pushing the screw in: > 0
    assert axial[2] == 0.0 and not np.signbit(axial[2]) and not in_contact[2]
    assert (torque[0], peak, held) == (0.5, 0.5, True)
    assert housing.tolist() == [-0.5, 0.0, 0.0]
    # no screw placed: the contacts are still read, no row is, nothing is held on the housing
    n, peak, held = screw_measure(
        g1, g2, adr, dim, frame, pos, efc_type, efc_id, efc_force, site_xpos, site_xmat, xmat,
        np.zeros(3), bit, 1, screw_of_geom, np.array([0]), np.full(3, -1), np.arange(3),
        np.arange(3), eq_t, lim_t, -1.0, 1.0, placed, engaged, in_contact, torque, axial, clamp,
        wrench, touched, n, np.zeros(6), housing, False,
    )  # fmt: skip
    assert (n, peak, held) == (2, 0.0, False) and not housing.any()


_SIGNATURES = """
import importlib, json, numba
from sim.kernels import warm
from sim.scenarios import abuse, two_screws
names = ("cell", "control", "safety", "screw")
mods = [importlib.import_module("sim.kernels." + n) for n in names]
def sigs():
    return {m.__name__ + "." + n: [str(s) for s in f.signatures] for m in mods
            for n, f in vars(m).items() if isinstance(f, numba.core.registry.CPUDispatcher)}
warm.main()
after_warm = sigs()
two_screws.run({}, seed=11)
abuse.run({}, seed=0)
print(json.dumps({"warm": after_warm, "after": sigs()}))
"""


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_warm_up_compiles_every_kernel_the_scenarios_call() -> None:
    """In a fresh process (numba's compiled signatures are per process): after ``python -m
    sim.kernels.warm``'s insert run, the two-screw task and every abuse case (faults, brake,
    pushes, drags) call no kernel with argument types it has not compiled, so that a warmed
    cache leaves nothing to compile inside a live tick."""
    import json
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-c", _SIGNATURES], capture_output=True, text=True, timeout=540
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.splitlines()[-1])
    warm, after = out["warm"], out["after"]
    new = {k: sorted(set(after[k]) - set(warm[k])) for k in after if set(after[k]) - set(warm[k])}
    assert new == {}, new
    # the kernels a tick calls from Python are all among the warmed (the 0-signature ones are
    # helpers called only from other kernels, e.g. the controller's parts from controller_step)
    for name in ("cell.gather_state", "cell.joint_drive", "cell.geom_pair_contacts",
                 "control.controller_step", "safety.arm_guard", "screw.screw_heads",
                 "screw.screw_hex", "screw.screw_rows", "screw.screw_measure"):  # fmt: skip
        assert warm[f"sim.kernels.{name}"], name
    assert sum(1 for s in warm.values() if s) >= 12
