"""Compiled per-tick passes of the screws and the drill (:mod:`sim.screw`): the bit above each
head, the thread friction, the hex lock's engagement and cam-out, and the bit-on-screw
measurement from this step's contacts and constraint rows.

:func:`screw_heads` then, with the bit near a screw, :func:`screw_hex` (after ``mj_step1``), and
:func:`screw_measure`, or :func:`screw_rows` with no bit-screw contact (after ``mj_step2``), are
the drive's whole tick, each one call over the drive's per-screw arrays (:class:`sim.screw.state.
ScrewTable`, one row per screw k); the smaller kernels are their parts. Positions [m] and
forces [N] in world (X_B) axes, torques [N·m], angles [rad]; site_xpos (nsite, 3), site_xmat
(nsite, 9) and the other MjData/MjModel arrays as MuJoCo holds them.
"""

from __future__ import annotations

import math

import numpy as np

from sim.kernels import jit as _jit

#: :func:`hex_engagement`'s configuration array, in this order: the bit's lateral tolerance
#: [m], cos of its angle tolerance, the insertion that engages [m], the axial force that
#: engages [N], the insertion of full engagement [m], the shallow cam-out torque at no axial
#: force [N·m] and its gain [m], the strip torque [N·m]; then :func:`thread_friction`'s: the
#: height above a head within which the lock looks at it [m], the run-down torque [N·m], its
#: load term [m] and the seated head's friction term [m]
HEX_FIELDS = (
    "lateral_tol", "cos_tol", "insert_engage", "engage_force", "full_engage", "cam_base",
    "cam_gain", "strip", "far", "rundown", "rundown_load", "seat_friction",
)  # fmt: skip
_LAT, _COS, _INS, _FENG, _FULL, _CAMB, _CAMG, _STRIP, _FAR, _RUN, _LOAD, _SEAT = range(12)
#: :func:`hex_engagement`'s event codes (column 1 of an event row) and cam-out causes
#: (column 2; 0 for the other events)
EV_ENGAGED, EV_CAM_OUT, EV_DISENGAGED = 1, 2, 3
CAUSES = ("", "tilt", "lifted", "shallow", "strip")
#: an event row: screw, code, cause, torque [N·m], axial force [N], insertion [m], tilt [deg]
EV_SIZE = 7


@_jit
def heads_along(
    tip: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    head_sites: np.ndarray,
    along: np.ndarray,
) -> float:
    """along[k] ← (p_tip − p_head,k) · z_k, the bit tip's height above each screw head along
    its outward axis z_k (column 2 of the head site's rotation) [m]; site_xpos (nsite, 3),
    site_xmat (nsite, 9) as MjData holds them. Returns the smallest (inf with no screw)."""
    low = math.inf
    for k in range(head_sites.shape[0]):
        h = head_sites[k]
        acc = 0.0
        for i in range(3):
            acc += (tip[i] - site_xpos[h, i]) * site_xmat[h, 3 * i + 2]
        along[k] = acc
        if math.isnan(acc) or math.isnan(low):  # a NaN height is the lowest (the impact
            low = math.nan  # check looks at it)
        else:
            low = min(low, acc)
    return low


@_jit
def thread_friction(
    turn_v: np.ndarray,
    placed: np.ndarray,
    engaged: np.ndarray,
    axial: np.ndarray,
    clamp: np.ndarray,
    along: np.ndarray,
    far_m: float,
    rundown_nm: float,
    load_m: float,
    seat_m: float,
    frictionloss: np.ndarray,
    visit: np.ndarray,
) -> int:
    """:func:`screw_heads`' pass over the placed screws k: the thread's
    friction torque on the turn hinge, frictionloss[turn_v[k]] ← rundown_nm + load_m·max(axial[k],
    0) + seat_m·clamp[k] [N·m] (the bit's push [N] during run-down, the seated head's clamp
    force [N] after); returns n with visit[:n] (ascending) the screws the hex lock must look
    at: engaged, or the bit tip not more than far_m above the head (along[k], NaN included)."""
    n = 0
    for k in range(placed.shape[0]):
        if not placed[k]:
            continue
        a = axial[k]
        frictionloss[turn_v[k]] = rundown_nm + load_m * (0.0 if a < 0.0 else a) + seat_m * clamp[k]
        if engaged[k] or not along[k] > far_m:
            visit[n] = k
            n += 1
    return n


@_jit
def bit_screw_wrenches(
    geom1: np.ndarray,
    geom2: np.ndarray,
    efc_address: np.ndarray,
    dim: np.ndarray,
    efc_force: np.ndarray,
    frame: np.ndarray,
    pos: np.ndarray,
    site_xpos: np.ndarray,
    bit: int,
    screw_of_geom: np.ndarray,
    head_sites: np.ndarray,
    f6: np.ndarray,
    wrench: np.ndarray,
    in_contact: np.ndarray,
    touched: np.ndarray,
) -> int:
    """Every contact between the bit's geom and a screw's (``screw_of_geom``: geom → screw
    index, −1 none), in contact order: its force in the contact frame as ``mj_contactForce``
    gives it for an elliptic cone (f6[:dim] ← efc_force[efc_address :][:dim], 0 for a contact
    without a constraint row, efc_address < 0), added to the screw's row of ``wrench``
    (nscrew, 6) by :func:`add_contact_wrench` about its head site; ``in_contact[k]`` set where
    the normal force is > 0. Contact fields (geom1 … pos) as MjData's contact list holds them
    (ncon,), frame (ncon, 9). touched[:n] ← the screws met, in the order first met; returns n.
    Rows and flags of other screws are left as they are (the caller clears the last ones)."""
    n = 0
    for i in range(geom1.shape[0]):
        if geom1[i] == bit:
            other, screw_first = geom2[i], False
        elif geom2[i] == bit:
            other, screw_first = geom1[i], True
        else:
            continue
        k = screw_of_geom[other]
        if k < 0:
            continue
        for j in range(6):
            f6[j] = 0.0
        a = efc_address[i]
        if a >= 0:
            for j in range(dim[i]):
                f6[j] = efc_force[a + j]
        add_contact_wrench(f6, frame[i], pos[i], site_xpos[head_sites[k]], screw_first, wrench[k])
        seen = False
        for j in range(n):
            if touched[j] == k:
                seen = True
        if not seen:
            touched[n] = k
            n += 1
        if f6[0] > 0.0:
            in_contact[k] = True
    return n


@_jit
def add_contact_wrench(
    f6: np.ndarray,
    frame: np.ndarray,
    pos: np.ndarray,
    head: np.ndarray,
    screw_first: bool,
    wrench: np.ndarray,
) -> None:
    """wrench (6,) += the contact's force on the screw, rotated to world (frame rows: normal,
    tangents; f6 the force geom1 exerts on geom2 in that frame, negated when the screw is
    geom1), and its moment about the head site: (pos − head) × f [N, N·m]."""
    s = -1.0 if screw_first else 1.0
    f0 = s * (frame[0] * f6[0] + frame[3] * f6[1] + frame[6] * f6[2])
    f1 = s * (frame[1] * f6[0] + frame[4] * f6[1] + frame[7] * f6[2])
    f2 = s * (frame[2] * f6[0] + frame[5] * f6[1] + frame[8] * f6[2])
    r0, r1, r2 = pos[0] - head[0], pos[1] - head[1], pos[2] - head[2]
    wrench[0] += f0
    wrench[1] += f1
    wrench[2] += f2
    wrench[3] += r1 * f2 - r2 * f1
    wrench[4] += r2 * f0 - r0 * f2
    wrench[5] += r0 * f1 - r1 * f0


@_jit
def hex_engagement(
    k: int,
    tip: np.ndarray,
    bit_z: np.ndarray,
    spindle: float,
    head: int,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    turn: float,
    engaged: np.ndarray,
    slipped: np.ndarray,
    slip_ref: np.ndarray,
    torque: np.ndarray,
    axial: np.ndarray,
    lateral: np.ndarray,
    cfg: np.ndarray,
    drill_on: bool,
    lock_length: float,
    eq: int,
    eq_active: np.ndarray,
    eq_data: np.ndarray,
    ev: np.ndarray,
) -> bool:
    """One tick of screw k's hex lock (sim.screw.engagement): engage, keep or lose it.

    From the bit tip ``tip`` and its axis ``bit_z`` (world), the head site ``head``'s frame
    (z_out = its column 2), the spindle angle and the screw's turn [rad], the axial force and
    the torque the lock transmitted last step (``axial[k]``, ``torque[k]``): sets lateral[k]
    (the tip's distance from the axis), engaged[k], slipped[k] and slip_ref[k]. Engaging
    activates equality ``eq`` and holds the tendon at its present value ``lock_length`` (
    ``eq_data[eq, 0]``); losing the lock deactivates it. Returns True with ``ev`` (EV_SIZE,)
    the event when one happens."""
    z0, z1, z2 = site_xmat[head, 2], site_xmat[head, 5], site_xmat[head, 8]
    r0 = tip[0] - site_xpos[head, 0]
    r1 = tip[1] - site_xpos[head, 1]
    r2 = tip[2] - site_xpos[head, 2]
    along = r0 * z0 + r1 * z1 + r2 * z2
    l0, l1, l2 = r0 - along * z0, r1 - along * z1, r2 - along * z2
    lat = math.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
    lateral[k] = lat
    tilt_cos = -(bit_z[0] * z0 + bit_z[1] * z1 + bit_z[2] * z2)
    tilted = tilt_cos < cfg[_COS]
    aligned = lat <= cfg[_LAT] and not tilted
    insertion = -along  # how deep the bit tip is in the socket [m]
    rel_angle = spindle - turn
    lost = 0  # a CAUSES index
    happened = False
    if not engaged[k]:
        rearm = not slipped[k] or abs(rel_angle - slip_ref[k]) >= math.pi / 3.0
        if aligned and insertion >= cfg[_INS] and axial[k] >= cfg[_FENG] and rearm:
            engaged[k], slipped[k] = True, False
            eq_active[eq] = 1  # lock rotor + spindle − turn at its present value
            eq_data[eq, 0] = lock_length
            ev[1], ev[2], happened = EV_ENGAGED, 0, True
    elif tilted:
        lost = 1
    elif insertion < 0.5 * cfg[_INS]:
        lost = 2
    if not engaged[k]:
        return happened
    tau = torque[k]  # transmitted last step (screw_measure)
    if lost == 0:
        if insertion < cfg[_FULL]:
            a = axial[k]
            if abs(tau) > cfg[_CAMB] + cfg[_CAMG] * (0.0 if a < 0.0 else a):
                lost = 3
        elif abs(tau) > cfg[_STRIP]:
            lost = 4
    if lost == 0:
        return happened
    engaged[k] = False
    eq_active[eq] = 0
    # a bit drawn off a screw with the drill off is a release, not a cam-out
    camming = drill_on and abs(tau) > 0.5 * cfg[_CAMB]
    if camming or lost >= 3:
        slipped[k], slip_ref[k] = True, rel_angle
        ev[1], ev[2] = EV_CAM_OUT, lost
    else:
        ev[1], ev[2] = EV_DISENGAGED, 0
    ev[3], ev[4], ev[5] = tau, axial[k], insertion
    ev[6] = math.degrees(math.acos(tilt_cos if tilt_cos < 1.0 else 1.0))
    return True


@_jit
def screw_heads(
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    tcp: int,
    head_sites: np.ndarray,
    turn_v: np.ndarray,
    placed: np.ndarray,
    engaged: np.ndarray,
    axial: np.ndarray,
    clamp: np.ndarray,
    along: np.ndarray,
    cfg: np.ndarray,
    frictionloss: np.ndarray,
    visit: np.ndarray,
) -> tuple[float, int]:
    """sim.screw.drive.ScrewDrive.apply with a screw placed, its first pass (all a tick needs
    while the bit is away from every screw): along[k] ← the bit tip's (site ``tcp``) height
    above each head (:func:`heads_along`) and the placed screws' thread friction into
    ``frictionloss`` (:func:`thread_friction`). Returns (the lowest along, n) with visit[:n]
    the screws :func:`screw_hex` must look at."""
    low = heads_along(site_xpos[tcp], site_xpos, site_xmat, head_sites, along)
    n = thread_friction(
        turn_v, placed, engaged, axial, clamp, along, cfg[_FAR], cfg[_RUN], cfg[_LOAD],
        cfg[_SEAT], frictionloss, visit,
    )  # fmt: skip
    return low, n


@_jit
def screw_hex(
    visit: np.ndarray,
    n: int,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    tcp: int,
    qpos: np.ndarray,
    rotor_q: int,
    spindle_q: int,
    head_sites: np.ndarray,
    turn_q: np.ndarray,
    tendon: np.ndarray,
    eq: np.ndarray,
    placed: np.ndarray,
    engaged: np.ndarray,
    slipped: np.ndarray,
    slip_ref: np.ndarray,
    torque: np.ndarray,
    axial: np.ndarray,
    lateral: np.ndarray,
    cfg: np.ndarray,
    drill_on: bool,
    ten_length: np.ndarray,
    tendon_length0: np.ndarray,
    eq_active: np.ndarray,
    eq_data: np.ndarray,
    xfrc_applied: np.ndarray,
    housing_body: int,
    housing_torque: np.ndarray,
    events: np.ndarray,
) -> int:
    """sim.screw.drive.ScrewDrive.apply's second pass, for the screws visit[:n] (ascending,
    from :func:`screw_heads`): :func:`hex_engagement` for each, lateral[k] ← NaN for the other
    placed ones (computed when asked); and, while a lock holds, the locks' reaction
    ``housing_torque`` (3,) added to the housing's torque in ``xfrc_applied``. The bit's angle
    relative to the housing is qpos[rotor_q] + qpos[spindle_q] (rotor + clutch slip). Returns
    n_ev with events[:n_ev] (nscrew, EV_SIZE) this tick's engagements and losses, in screw
    order."""
    j = 0
    for k in range(placed.shape[0]):  # visit[:n] ascending
        if j < n and visit[j] == k:
            j += 1
        elif placed[k]:
            lateral[k] = math.nan  # the bit far from it: computed when asked
    tip = site_xpos[tcp]
    spindle = qpos[rotor_q] + qpos[spindle_q]
    bit_z = np.empty(3)
    for i in range(3):
        bit_z[i] = site_xmat[tcp, 3 * i + 2]
    n_ev = 0
    any_engaged = False
    for j in range(n):
        k = visit[j]
        t = tendon[k]
        ev = events[n_ev]
        if hex_engagement(
            k, tip, bit_z, spindle, head_sites[k], site_xpos, site_xmat, qpos[turn_q[k]],
            engaged, slipped, slip_ref, torque, axial, lateral, cfg, drill_on,
            ten_length[t] - tendon_length0[t], eq[k], eq_active, eq_data, ev,
        ):  # fmt: skip
            ev[0] = k
            n_ev += 1
        any_engaged = any_engaged or engaged[k]
    if any_engaged:
        for i in range(3):
            xfrc_applied[housing_body, 3 + i] += housing_torque[i]
    return n_ev


@_jit
def screw_rows(
    efc_type: np.ndarray,
    efc_id: np.ndarray,
    efc_force: np.ndarray,
    eq_type: int,
    lim_type: int,
    screw_of_eq: np.ndarray,
    screw_of_jnt: np.ndarray,
    engaged: np.ndarray,
    placed: np.ndarray,
    depth_q: np.ndarray,
    qpos: np.ndarray,
    lo: float,
    hi: float,
    torque: np.ndarray,
    clamp: np.ndarray,
    xmat: np.ndarray,
    spindle_body: int,
    housing_torque: np.ndarray,
) -> tuple[float, bool]:
    """The constraint-row half of :func:`screw_measure` (all a step needs with no bit-screw
    contact now or at the last call), with a screw placed. Per placed screw k, from this
    step's rows (efc_type, efc_id, efc_force (nefc,)): the torque its engaged hex lock
    transmits (torque[k] = −f of its equality row, + = tightening) and the clamp force of its
    seat limit (clamp[k] = |f| of its joint-limit row) [N·m, N], 0 without a row; limit rows
    are looked at only when a placed screw's depth lies outside (lo, hi), within the joints'
    margin of its range. Then the locks' reaction to put back on the housing, housing_torque ←
    Σ f · z of the spindle body (``xmat`` (nbody, 9)), 0 when no lock holds. Returns (the
    largest |f| of a lock now, whether housing_torque is not 0)."""
    for k in range(placed.shape[0]):
        if placed[k]:
            torque[k] = 0.0
            clamp[k] = 0.0
    any_engaged = False
    check_lim = False
    for k in range(placed.shape[0]):
        any_engaged = any_engaged or engaged[k]
        if placed[k] and not lo < qpos[depth_q[k]] < hi:
            check_lim = True
    fsum, peak = 0.0, 0.0
    for r in range(efc_type.shape[0]):
        t = efc_type[r]
        if t == eq_type and any_engaged:
            k = screw_of_eq[efc_id[r]]
            if k >= 0 and engaged[k]:
                f = efc_force[r]  # on the tendon rotor + spindle − turn
                torque[k] = -f
                fsum += f
                peak = max(peak, abs(f))
        elif t == lim_type and check_lim:
            k = screw_of_jnt[efc_id[r]]
            if k >= 0 and placed[k]:
                clamp[k] = abs(efc_force[r])
    # the spindle receives +f about its axis; the hinges put −f on the housing, which the
    # housing must not feel (the screw, not the housing, resists the bit)
    for i in range(3):
        housing_torque[i] = 0.0 + fsum * xmat[spindle_body, 3 * i + 2] if fsum != 0.0 else 0.0
    return peak, fsum != 0.0


@_jit
def screw_measure(
    geom1: np.ndarray,
    geom2: np.ndarray,
    efc_address: np.ndarray,
    dim: np.ndarray,
    frame: np.ndarray,
    pos: np.ndarray,
    efc_type: np.ndarray,
    efc_id: np.ndarray,
    efc_force: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    xmat: np.ndarray,
    qpos: np.ndarray,
    bit: int,
    spindle_body: int,
    screw_of_geom: np.ndarray,
    screw_of_eq: np.ndarray,
    screw_of_jnt: np.ndarray,
    head_sites: np.ndarray,
    depth_q: np.ndarray,
    eq_type: int,
    lim_type: int,
    lo: float,
    hi: float,
    placed: np.ndarray,
    engaged: np.ndarray,
    in_contact: np.ndarray,
    torque: np.ndarray,
    axial: np.ndarray,
    clamp: np.ndarray,
    wrench: np.ndarray,
    touched: np.ndarray,
    n_touched: int,
    f6: np.ndarray,
    housing_torque: np.ndarray,
    any_placed: bool,
) -> tuple[int, float, bool]:
    """sim.screw.wrench.BitScrewWrench.measure, right after mj_step2: the screws the bit
    touched at the last call (touched[:n_touched]) back to no wrench, no contact, no axial
    force; this step's bit-screw contacts (contact fields (ncon,) as MjData's list holds them,
    frame (ncon, 9); empty arrays for none) summed per screw (:func:`bit_screw_wrenches`) and
    each touched placed screw's axial force, axial[k] = wrench[k, :3] · z_in with z_in = −z of
    its head site (into the hole); then, with a screw placed, the hex locks' torques and the
    seats' clamp forces from the constraint rows (:func:`screw_rows`, with its row types and
    depth window) and the locks' reaction to put back
    on the housing, housing_torque ← Σ f · z of the spindle body (``xmat`` (nbody, 9)).

    Returns (n, the largest |torque| of a lock now, whether housing_torque is not 0) with
    touched[:n] the screws the bit touches now."""
    for j in range(n_touched):
        k = touched[j]
        for i in range(6):
            wrench[k, i] = 0.0
        in_contact[k] = False
        axial[k] = 0.0
    n = 0
    if geom1.shape[0]:
        n = bit_screw_wrenches(
            geom1, geom2, efc_address, dim, efc_force, frame, pos, site_xpos, bit,
            screw_of_geom, head_sites, f6, wrench, in_contact, touched,
        )  # fmt: skip
    for j in range(n):
        k = touched[j]
        if placed[k]:
            h = head_sites[k]
            axial[k] = 0.0 - (  # (0 − x: +0 for a zero force, as the sum it replaces)
                wrench[k, 0] * site_xmat[h, 2]
                + wrench[k, 1] * site_xmat[h, 5]
                + wrench[k, 2] * site_xmat[h, 8]
            )
    if not any_placed:
        for i in range(3):
            housing_torque[i] = 0.0  # no lock can hold
        return n, 0.0, False
    peak, held = screw_rows(
        efc_type, efc_id, efc_force, eq_type, lim_type, screw_of_eq, screw_of_jnt, engaged,
        placed, depth_q, qpos, lo, hi, torque, clamp, xmat, spindle_body, housing_torque,
    )  # fmt: skip
    return n, peak, held


@_jit
def approach_speed(
    along: np.ndarray,
    reach: float,
    placed: np.ndarray,
    in_contact: np.ndarray,
    stiff: bool,
    tcp: int,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    head_sites: np.ndarray,
    vel: np.ndarray,
    have_vel: bool,
    dt: float,
) -> float:
    """sim.screw.impact.ImpactSubsteps: the fastest approach [m/s] of the bit tip (site
    ``tcp``, linear velocity ``vel`` (3,) in world) along a screw's axis into it, among the
    placed screws within ``reach`` of it (along[k] ≤ reach) that it could reach within the tick
    (height above the head < v dt + 2 mm) and, unless ``stiff``, does not touch; 0 when none.
    Without the velocity (``have_vel`` False) returns −1 as soon as a screw needs it."""
    best = 0.0
    tip = site_xpos[tcp]
    for k in range(along.shape[0]):
        if not along[k] <= reach or not placed[k] or (in_contact[k] and not stiff):
            continue
        if not have_vel:
            return -1.0
        h = head_sites[k]
        z0, z1, z2 = site_xmat[h, 2], site_xmat[h, 5], site_xmat[h, 8]
        a = (tip[0] - site_xpos[h, 0]) * z0 + (tip[1] - site_xpos[h, 1]) * z1
        a += (tip[2] - site_xpos[h, 2]) * z2
        v_in = -(vel[0] * z0 + vel[1] * z1 + vel[2] * z2)  # > 0: towards the screw
        if v_in > best and a < v_in * dt + 2e-3:
            best = v_in
    return best
