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

from sim.kernels.screw import screw_measure, screw_rows
from sim.screw.state import ScrewSlot, ScrewTable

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
    """Id lookups (geom, equality, joint → screw index) resolved once, and the measurement
    into the drive's :class:`ScrewTable` (wrench, in_contact, axial, torque, clamp)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        screws: list[ScrewSlot],
        table: ScrewTable,
        bit_geom: int,
        spindle_body: int,
    ) -> None:
        self.m = model
        self.screws = screws
        self.table = table
        self.bit_geom = bit_geom
        self.spindle_body = spindle_body
        # id -> screw index (−1: none), for the compiled per-tick reads of contacts and rows
        self._screw_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        for k, s in enumerate(screws):
            self._screw_of_geom[list(s.geoms)] = k
        self._screw_of_eq = np.full(max(model.neq, 1), -1, dtype=np.int64)
        self._screw_of_jnt = np.full(max(model.njnt, 1), -1, dtype=np.int64)
        for k, s in enumerate(screws):
            self._screw_of_eq[s.eq] = k
            self._screw_of_jnt[s.depth_jnt] = k
        dj = [s.depth_jnt for s in screws] or [0]
        margin = float(model.jnt_margin[dj].max()) + 1e-6
        # MuJoCo makes a joint-limit row only within jnt_margin of the range (or past it): the
        # row scan looks for one only when a placed screw's depth is not 1 µm further inside
        self._depth_inside = (
            float(model.jnt_range[dj, 0].max()) + margin,
            float(model.jnt_range[dj, 1].min()) - margin,
        )
        ns = len(screws)
        self._depth_q = np.array([s.depth_q for s in screws] or [0], dtype=np.int64)[:ns]
        if model.opt.cone != mujoco.mjtCone.mjCONE_ELLIPTIC:  # (models/cell.xml sets it)
            raise ValueError("the bit-screw wrench reads contact forces of an elliptic cone")
        #: each screw's head site id (nscrew,) int64 (sim.screw.drive's passes read it too)
        self.head_sites = np.array([sl.head_site for sl in screws], dtype=np.int64)
        self._touched = np.zeros(ns, dtype=np.int64)  # touched[:n]: the screws the bit touches
        self._n_touched = 0
        self._f6 = np.zeros(6)
        # contact fields for a step without contacts (the kernel's types: MjData's for one)
        self._no_i = np.zeros(0, dtype=np.int32)
        self._no_f = np.zeros((0, 9))
        self._no_p = np.zeros((0, 3))
        self._work_nv: np.ndarray | None = None
        self.housing_torque = np.zeros(3)  # the hex locks' reaction put back (sim.screw.drive)
        self._housing_set = False  # housing_torque holds a non-zero value
        self.peak_torque = 0.0

    def clear(self, k: int) -> None:
        """Screw ``k`` was placed or removed: it starts from no force (torque, clamp, axial)."""
        t = self.table
        t.torque[k] = t.clamp[k] = t.axial[k] = 0.0

    def measure(self, data: mujoco.MjData, any_placed: bool) -> None:
        """This step's bit-on-screw wrenches and constraint forces, right after mj_step2, in
        one compiled call (:func:`sim.kernels.screw.screw_measure`; :func:`~sim.kernels.screw.
        screw_rows` alone when the bit touches no screw now and touched none at the last call).

        **Contacts.** For every contact between ``bit_tip`` and a screw geom, the force in the
        contact frame as ``mj_contactForce`` gives it (this step's ``efc_force`` rows, an
        elliptic cone; rows of ``contact.frame``: normal from geom1 to geom2, then two tangents,
        world axes); it is the force geom1 exerts on geom2, so it is rotated to world and taken
        with + when the screw is geom2, − when it is geom1, then summed. The result is the net
        force [N] and torque about the head site [N m] on the screw, in world (the table's
        ``wrench``), and the axial force [N] = net force along the screw's insertion axis (−z
        of X_S, into the hole): signed, > 0 pushing the screw in, < 0 pulling it out. Rim
        contacts that push sideways or upward cancel instead of adding (the axial force is
        *not* a sum of magnitudes). ``in_contact`` where the normal force is > 0. Only the
        screws the bit touches now or touched at the last call are written.

        **Constraint rows** (with a screw placed). The torque each hex lock transmits
        (``torque``, + = tightening, −f of its equality row) and the clamp force of the seat
        limit (``clamp``, N); rows are matched to screws through id lookups, no search. The
        locks' reaction, put back on the housing by sim.screw.drive: ``housing_torque``.
        """
        t = self.table
        lo, hi = self._depth_inside
        ncon = data.ncon
        if not ncon and not self._n_touched:  # no contact now or at the last call: the rows
            if any_placed:
                peak, self._housing_set = screw_rows(
                    data.efc_type, data.efc_id, data.efc_force, _EQ, _LIM, self._screw_of_eq,
                    self._screw_of_jnt, t.engaged, t.placed, self._depth_q, data.qpos, lo, hi,
                    t.torque, t.clamp, data.xmat, self.spindle_body, self.housing_torque,
                )  # fmt: skip
                if peak > self.peak_torque:
                    self.peak_torque = peak
            elif self._housing_set:
                self.release_housing()
            return
        if ncon:
            con = data.contact  # its fields (ncon,): MuJoCo's binding sizes them by ncon
            g1, g2, adr, dim = con.geom1, con.geom2, con.efc_address, con.dim
            frame, pos = con.frame, con.pos
        else:
            g1 = g2 = adr = dim = self._no_i
            frame, pos = self._no_f, self._no_p
        n, peak, self._housing_set = screw_measure(
            g1, g2, adr, dim, frame, pos, data.efc_type, data.efc_id, data.efc_force,
            data.site_xpos, data.site_xmat, data.xmat, data.qpos, self.bit_geom,
            self.spindle_body, self._screw_of_geom, self._screw_of_eq, self._screw_of_jnt,
            self.head_sites, self._depth_q, _EQ, _LIM, lo, hi, t.placed, t.engaged,
            t.in_contact, t.torque, t.axial, t.clamp, t.wrench, self._touched,
            self._n_touched, self._f6, self.housing_torque, any_placed,
        )  # fmt: skip
        self._n_touched = n
        if peak > self.peak_torque:
            self.peak_torque = peak

    def release_housing(self) -> None:
        """No hex lock holds: the reaction on the housing is 0 (the last screw was removed,
        e.g. by a reset, before a step read the rows again)."""
        self.housing_torque[:] = 0.0
        self._housing_set = False

    @property
    def idle(self) -> bool:
        """Nothing to read or to clear: no screw was touched at the last call and no hex-lock
        reaction is held (with no screw placed, reading this step would change nothing)."""
        return not self._n_touched and not self._housing_set

    def joint_reaction_axial(self, data: mujoco.MjData, index: int) -> float:
        """The axial force of the bit on screw ``index`` [N] inferred from the screw's own joint
        equation instead of the contacts: along the depth slide (= insertion axis),
        ``(M q̈ + bias − applied)[depth] − (J^T f)[depth]`` over every constraint row that is not
        a contact (the thread equality, the seating limit). Equals :meth:`measure`'s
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
