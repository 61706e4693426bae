"""What the bit does to each screw, measured from this step's MuJoCo constraint forces.

- The net signed contact wrench of the bit on each screw (the contact forces as
  ``mj_contactForce`` gives them, read from ``efc_force``; world axes, torque about the head
  site [N, N m]) and its axial component [N] along the insertion axis
  (−z of X_S): the one force thread friction, engagement, cam-out and the figures use.
- The torque each hex lock transmits [N m] (+ = tightening) and the clamp force of the seat
  limit [N], from the equality and joint-limit rows.
- ``joint_reaction_axial``: the same axial force inferred from the screw's joint equation, for
  checks.

Read right after mj_step2, while ``efc_force`` still belongs to this step's contacts (after
mj_step1 the rows are rebuilt).
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim.kernels.cell import bit_screw_wrenches, screw_constraint_rows
from sim.screw.state import ScrewSlot

_EQ = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)
_LIM = int(mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT)
_CONTACTS = [
    int(c)
    for c in (
        mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS,
        mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL,
        mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC,
    )
]


class BitScrewWrench:
    """Id lookups (geom, equality, joint → screw index) resolved once, and the measurement."""

    def __init__(
        self, model: mujoco.MjModel, screws: list[ScrewSlot], bit_geom: int, spindle_body: int
    ) -> None:
        self.m = model
        self.screws = screws
        self.bit_geom = bit_geom
        self.spindle_body = spindle_body
        geom_screw = {g: k for k, s in enumerate(screws) for g in s.geoms}
        # id -> screw index (−1: none), for the vectorised per-tick reads of contacts and rows
        self._screw_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        for g, k in geom_screw.items():
            self._screw_of_geom[g] = k
        self._screw_of_eq = np.full(max(model.neq, 1), -1, dtype=np.int64)
        self._screw_of_jnt = np.full(max(model.njnt, 1), -1, dtype=np.int64)
        for k, s in enumerate(screws):
            self._screw_of_eq[s.eq] = k
            self._screw_of_jnt[s.depth_jnt] = k
        dj = [s.depth_jnt for s in screws] or [0]
        margin = float(model.jnt_margin[dj].max()) + 1e-6
        self._depth_inside = (
            float(model.jnt_range[dj, 0].max()) + margin,
            float(model.jnt_range[dj, 1].min()) - margin,
        )
        self._touched: list[int] = []  # screws whose wrench is non-zero (the last measure)
        ns = len(screws)
        # Per screw, as arrays for the kernels (the slots keep the same values): placed and
        # engaged (set through `set_flags` wherever a slot's flag changes), the bit's axial
        # force [N], the lock's torque [N m] and the seat's clamp force [N] of the last measure.
        self.placed = np.zeros(ns, dtype=np.bool_)
        self.engaged = np.zeros(ns, dtype=np.bool_)
        self.axial = np.zeros(ns)
        self._depth_q = np.array([s.depth_q for s in screws] or [0], dtype=np.int64)[:ns]
        self._torque = np.zeros(ns)
        self.clamp = np.zeros(ns)
        self._nonzero = np.zeros(ns, dtype=np.int64)
        self._rows: list[int] = []  # screws whose slot holds a non-zero torque or clamp
        if model.opt.cone != mujoco.mjtCone.mjCONE_ELLIPTIC:  # (models/cell.xml sets it)
            raise ValueError("the bit-screw wrench reads contact forces of an elliptic cone")
        # the slots' wrenches as rows of one array (the kernel writes them), their head sites,
        # in-contact flags and the screws touched at a step
        self._wrench = np.zeros((ns, 6))
        for k, sl in enumerate(screws):
            self._wrench[k] = sl.wrench
            sl.wrench = self._wrench[k]
        #: each screw's head site id (nscrew,) int64 (sim.screw.drive's passes read it too)
        self.head_sites = np.array([sl.head_site for sl in screws], dtype=np.int64)
        self._in_contact = np.zeros(ns, dtype=np.bool_)
        self._touched_buf = np.zeros(ns, dtype=np.int64)
        self._f6 = np.zeros(6)
        self._work_nv: np.ndarray | None = None
        self.housing_torque = np.zeros(3)  # the hex locks' reaction put back (sim.screw.drive)
        self._housing_set = False  # housing_torque holds a non-zero value
        self.peak_torque = 0.0

    def set_flags(self, k: int, reset: bool = False) -> None:
        """Screw ``k``'s slot was placed, removed, engaged or let go: its arrays follow;
        ``reset``: placed or removed, it starts from no force."""
        sl = self.screws[k]
        self.placed[k], self.engaged[k] = sl.placed, sl.engaged
        if reset:
            self._torque[k] = self.clamp[k] = self.axial[k] = 0.0

    def constraint_forces(self, data: mujoco.MjData, any_placed: bool) -> None:
        """Per screw, from this step's constraint rows: the torque the hex lock transmits
        (``torque``, + = tightening) and the clamp force of the seat limit (``clamp``, N).
        Rows are matched to screws through id lookups (one vectorised pass, no search); only
        the slots with a non-zero value now or at the last call are written (the others keep
        their 0), so idle screws cost nothing here."""
        if self._housing_set:
            self.release_housing()  # this step's rows decide it again
        if not any_placed:
            return  # no screw: no row to read (the common case between screws)
        lo, hi = self._depth_inside
        # MuJoCo makes a joint-limit row only within jnt_margin of the range (or past it): the
        # scan looks for one only when a placed screw's depth is not 1 µm further inside
        fsum, peak, nz = screw_constraint_rows(
            data.efc_type, data.efc_id, data.efc_force, _EQ, _LIM,  # (nefc,) each
            self._screw_of_eq, self._screw_of_jnt, self.engaged, self.placed, self._depth_q,
            data.qpos, lo, hi, self._torque, self.clamp, self._nonzero,
        )  # fmt: skip
        rows = self._nonzero[:nz].tolist() if nz else []
        screws, torque, clamp = self.screws, self._torque, self.clamp
        for k in (*self._rows, *rows):  # the last ones (now 0 if not in rows) and these
            sl = screws[k]
            if sl.placed:
                sl.torque, sl.clamp = float(torque[k]), float(clamp[k])
        self._rows = rows
        if fsum != 0.0:
            # the spindle receives +f about its axis; the hinges put −f on the housing, which
            # the housing must not feel (the screw, not the housing, resists the bit)
            axis = data.xmat[self.spindle_body].reshape(3, 3)[:, 2]
            self.housing_torque += fsum * axis
            self._housing_set = True
        self.peak_torque = max(self.peak_torque, peak)

    def release_housing(self) -> None:
        """No hex lock holds: the reaction on the housing is 0 (the last screw was removed,
        e.g. by a reset, before a step read the rows again)."""
        self.housing_torque[:] = 0.0
        self._housing_set = False

    @property
    def idle(self) -> bool:
        """Nothing to read or to clear: no screw was touched at the last call and no hex-lock
        reaction is held (with no screw placed, reading this step would change nothing)."""
        return not self._touched and not self._housing_set

    def contact_wrenches(self, data: mujoco.MjData) -> None:
        """Net signed wrench of the bit on each screw, from MuJoCo's contact forces.

        For every contact between ``bit_tip`` and a screw geom, the force in the contact frame
        as ``mj_contactForce`` gives it (this step's ``efc_force`` rows, an elliptic cone; rows
        of ``contact.frame``: normal from geom1 to geom2, then two tangents, world axes); it is
        the force geom1 exerts on geom2, so it is rotated to
        world and taken with + when the screw is geom2, − when it is geom1, then summed. The
        result is the net force [N] and torque about the head site [N m] on the screw, in world
        (``ScrewSlot.wrench``), and the axial force [N] = net force along the screw's insertion
        axis (−z of X_S, into the hole): signed, > 0 pushing the screw in, < 0 pulling it out.
        Rim contacts that push sideways or upward cancel instead of adding (the axial force is
        *not* a sum of magnitudes). The axial force is set as each placed screw's slot
        ``axial`` and in :attr:`axial` (0 where the bit does not touch). One compiled pass over
        the contacts (:func:`sim.kernels.cell.bit_screw_wrenches`); the screws the bit touched at
        the last call are the only others written (back to 0).
        """
        screws, axial = self.screws, self.axial
        for k in self._touched:
            sl = screws[k]
            sl.wrench[:] = 0.0
            sl.in_contact = False
            self._in_contact[k] = False
            sl.axial = axial[k] = 0.0
        touched: list[int] = []
        if data.ncon:
            con = data.contact  # its fields (ncon,): MuJoCo's binding sizes them by ncon
            n = bit_screw_wrenches(
                con.geom1, con.geom2, con.efc_address, con.dim, data.efc_force, con.frame,
                con.pos, data.site_xpos, self.bit_geom, self._screw_of_geom, self.head_sites,
                self._f6, self._wrench, self._in_contact, self._touched_buf,
            )  # fmt: skip
            if n:
                touched = self._touched_buf[:n].tolist()
                for k in touched:
                    screws[k].in_contact = bool(self._in_contact[k])
        self._touched = touched
        for k in touched:
            sl = screws[k]
            if sl.placed:
                z_in = -data.site_xmat[sl.head_site].reshape(3, 3)[:, 2]
                sl.axial = axial[k] = float(sl.wrench[:3] @ z_in)

    def joint_reaction_axial(self, data: mujoco.MjData, index: int) -> float:
        """The axial force of the bit on screw ``index`` [N] inferred from the screw's own joint
        equation instead of the contacts: along the depth slide (= insertion axis),
        ``(M q̈ + bias − applied)[depth] − (J^T f)[depth]`` over every constraint row that is not
        a contact (the thread equality, the seating limit). Equals :meth:`contact_wrenches`'s
        axial force when that one is right (sign, frame, summing). Call after mj_step2.
        """
        m = self.m
        s = self.screws[index]
        if self._work_nv is None or self._work_nv.shape[0] != m.nv:
            self._work_nv = np.zeros(m.nv)
        Ma = self._work_nv
        mujoco.mj_mulM(m, data, Ma, data.qacc)
        nefc = data.nefc
        f = data.efc_force[:nefc].copy()
        f[np.isin(data.efc_type[:nefc], _CONTACTS)] = 0.0
        jtf = np.zeros(m.nv)
        if nefc:
            mujoco.mj_mulJacTVec(m, data, jtf, f)
        d = s.depth_v
        return float(
            Ma[d] + data.qfrc_bias[d] - data.qfrc_applied[d] - data.qfrc_passive[d] - jtf[d]
        )
