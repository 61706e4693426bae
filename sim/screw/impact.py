"""Sub-stepping of a fast bit-on-screw impact, so the bit does not tunnel into head and plate.

Why (measured with ``cotwin run screw-physics``, the rig's 2 m/s impact at 300 N): MuJoCo
detects a contact only once the geoms overlap, so at a 1 ms step a bit arriving at 2 m/s is
first seen up to one step's travel (2 mm) inside the socket floor; the contact's time constant
then sets how much further it goes (solref ``timeconst``; MuJoCo clamps it to at least 2 steps,
"refsafe"). The bit contact's 5 ms (models/drill.xml: the compliance the 1 kHz adaptive loop
needs) let it sink 4.58 mm; 2 ms stops it within the step (1.81 mm, all detection lag); the
solimp impedance (d0, dwidth, width, midpoint, power) only scales the force inside the soft
width and cannot shorten the lag (1.81 mm with (0.5, 0.999, 0.3 mm)). Geom ``margin`` makes the
contact act ``margin`` early: with 2 mm on the bit it rests 2.8 mm above the floor, measured
alike with ``gap`` = 0 and ``gap`` = margin; MuJoCo instantiates a contact only once
dist < margin - gap and its force acts from there, so there is no speculative contact that
stays out of the way at rest. What removes the lag is a shorter step while the bit approaches
fast: n substeps of dt/n with the bit-socket contacts' (and the seat limit's) time constant at
MuJoCo's minimum 2 dt/n: 0.47 mm at 4 x 0.25 ms, but 4.59 mm at 4 x 0.25 ms with 5 ms kept.
MuJoCo docs: https://mujoco.readthedocs.io/en/latest/modeling.html#solver-parameters (solref
timeconst >= 2 timestep, solimp), .../computation/index.html#soft-constraints (reference
acceleration, impedance), .../XMLreference.html#body-geom (margin, gap, priority).

Result (the rig, 1 kHz, n = 5 at 2 m/s): the bit stops 0.18 mm into the floor within the tick
(a 13 kN spike inside the substeps), then rests on the soft 5 ms contact; the socket floor's
impedance 0.9999 beyond 0.4 mm (models/screw.xml) holds 300 N at 0.34 mm (0.44 mm with the
bit's 0.999 beyond 0.5 mm). Tunnel 0.458 mm, of which 0.026 mm head into plate (0.594 mm with
the old floor; 4.58 mm without the substeps).

When: the bit is not touching screw k, approaches it along its axis at ``v > trigger_speed_m_s``
and is close enough to reach it within the tick (``along < v dt + 2 mm``, along = bit tip above
the head top [m]); or the stiff contact is on and the bit still approaches faster than
``release_speed_m_s``. Then ``n = ceil(v dt / max_advance_m)`` (at most ``max_substeps``). Slow
approaches (a stroke at a few cm/s) never trigger it: the adaptive loop keeps its 5 ms contact,
and stiff contacts are switched on only from a free state (never onto a soft penetration).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sim.kernels.screw import approach_speed
from sim.screw.state import ScrewSlot, ScrewTable

_SITE = int(mujoco.mjtObj.mjOBJ_SITE)


class ImpactSubsteps:
    """Chooses the number of physics substeps of a tick and switches the bit-socket contacts'
    time constant for them; the stepping loop (sim.world, the screw rig) runs the substeps."""

    def __init__(
        self,
        model: mujoco.MjModel,
        screws: list[ScrewSlot],
        table: ScrewTable,
        head_sites: np.ndarray,
        bit_geom: int,
        tcp_site: int,
        trigger_speed_m_s: float = 0.1,
        release_speed_m_s: float = 0.05,
        max_advance_m: float = 0.4e-3,
        max_substeps: int = 16,
    ) -> None:
        self.m = model
        self.table = table
        self._heads = head_sites  # (nscrew,) int64, each screw's head site
        self.tcp = tcp_site
        self.trigger = trigger_speed_m_s
        self.release = release_speed_m_s
        self.max_advance = max_advance_m
        self.max_n = max_substeps
        self._geoms = np.array([bit_geom, *(g for s in screws for g in s.geoms)], dtype=np.int64)
        self._soft = model.geom_solref[self._geoms].copy()
        # the seat (depth limit) takes the blow next: stiff with the contacts
        self._limits = np.array([s.depth_jnt for s in screws], dtype=np.int64)
        self._soft_limits = model.jnt_solref[self._limits].copy()
        self._vel = np.zeros(6)  # the bit tip's [angular; linear] velocity (mj_objectVelocity)
        self._vlin = self._vel[3:]
        self.n = 1  # substeps of the current tick
        self.stiff = False
        #: the contacts' solref changed in the latest plan: rebuild the constraint rows
        #: (mj_step1) before stepping, with the tick's timestep / n
        self.changed = False
        #: ticks stepped with substeps, since construction (a read-out for scenarios/tests)
        self.ticks = 0

    def plan(self, data: mujoco.MjData, along: np.ndarray, reach: float) -> int:
        """Substeps for this tick from the state after mj_step1 (positions and velocities of
        the tick's start, ``model.opt.timestep`` = the tick), looking at the screws whose
        head the bit tip is at most ``reach`` above (``along`` (nscrew,) [m], from
        sim.screw.drive); switches the contacts' solref and returns n (1: a normal tick). The
        caller steps n times with timestep / n, after a fresh mj_step1 when n > 1 or
        ``changed``. The approach speed is :func:`sim.kernels.screw.approach_speed`'s."""
        dt = float(self.m.opt.timestep)
        args = (along, reach, self.table.placed, self.table.in_contact, self.stiff, self.tcp,
                data.site_xpos, data.site_xmat, self._heads, self._vlin)  # fmt: skip
        v = approach_speed(*args, False, dt)
        if v < 0.0:  # a screw to look at: the bit's velocity, then the speed
            mujoco.mj_objectVelocity(self.m, data, _SITE, self.tcp, self._vel, 0)
            v = approach_speed(*args, True, dt)
        if self.stiff:
            want = v > self.release
        else:
            want = v > self.trigger
        n = max(2, min(self.max_n, math.ceil(v * dt / self.max_advance))) if want else 1
        self.changed = n > 1 or self.stiff
        m = self.m
        if n == 1 and self.stiff:
            self.restore()
        elif n > 1:
            self.stiff = True
            m.geom_solref[self._geoms, 0] = m.jnt_solref[self._limits, 0] = 2.0 * dt / n
            m.geom_solref[self._geoms, 1] = m.jnt_solref[self._limits, 1] = 1.0
            self.ticks += 1
        self.n = n
        return n

    def restore(self) -> None:
        """The soft contacts and seat limits back (also when a run ends mid-impact)."""
        self.stiff = False
        self.n = 1
        self.m.geom_solref[self._geoms] = self._soft
        self.m.jnt_solref[self._limits] = self._soft_limits
