"""Per-tick read-outs of the screws and the drill, and the drive's per-screw slot.

Units SI: depth [m] from first thread engagement, angles [rad], torques [N m], forces [N];
wrenches in world axes, torque about the head site.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, slots=True)
class ScrewState:
    """Per screw, per tick. depth from first thread engagement [m], angle of the hinge [rad]."""

    index: int
    placed: bool
    depth_m: float
    angle_rad: float
    engaged: bool
    seated: bool
    torque_nm: float
    axial_force_n: float
    coupling_error_m: float
    lateral_offset_m: float


@dataclass(frozen=True, slots=True)
class CamOut:
    """One cam-out: the bit left the socket (or slipped in it) while transmitting torque.

    cause: "shallow" (bit less than ``full_engage_m`` deep, torque above what the axial force
    holds), "tilt" (bit axis beyond ``angle_tol_deg`` under torque), "lifted" (bit pulled out of
    the socket under torque), "strip" (fully engaged, torque above ``strip_torque_nm``).
    """

    t: float
    screw: int
    cause: str
    torque_nm: float
    axial_force_n: float
    insertion_m: float
    tilt_deg: float


@dataclass(frozen=True, slots=True)
class DrillState:
    on: bool
    speed_rpm: float
    motor_torque_nm: float
    clutch_slipping: bool
    engaged_screw: int | None
    cam_out_count: int


class ScrewTable:
    """The drive state of every screw, one row per screw k: what the compiled passes
    (sim.kernels.screw) read and write, and what each :class:`ScrewSlot` views.

    placed, engaged (the hex lock holds), slipped (cammed out, not re-armed yet), in_contact
    (the bit presses the screw) (nscrew,) bool; slip_ref, the relative angle at the last
    cam-out [rad]; torque, the lock's transmitted torque [N m]; axial, the bit's axial force
    [N]; clamp, the seated head's clamp force [N]; lateral, the bit tip's distance from the
    axis [m] (NaN: computed when asked) (nscrew,) float; wrench (nscrew, 6) the bit's net
    wrench on each screw, world axes, torque about the head site [N, N m].
    """

    __slots__ = (
        "axial", "clamp", "engaged", "in_contact", "lateral", "placed", "slip_ref", "slipped",
        "torque", "wrench",
    )  # fmt: skip

    def __init__(self, n: int) -> None:
        self.placed = np.zeros(n, dtype=np.bool_)
        self.engaged = np.zeros(n, dtype=np.bool_)
        self.slipped = np.zeros(n, dtype=np.bool_)
        self.in_contact = np.zeros(n, dtype=np.bool_)
        self.slip_ref = np.zeros(n)
        self.torque = np.zeros(n)
        self.axial = np.zeros(n)
        self.clamp = np.zeros(n)
        self.lateral = np.ones(n)
        self.wrench = np.zeros((n, 6))


def _column(name: str, cast: type) -> property:
    """Row k of the table's array ``name``, read as a Python ``cast`` (bool, float)."""

    def get(self: ScrewSlot) -> Any:
        return cast(getattr(self.table, name)[self.k])

    def put(self: ScrewSlot, value: Any) -> None:
        getattr(self.table, name)[self.k] = value

    return property(get, put, doc=f"row k of ScrewTable.{name}")


@dataclass(slots=True)
class ScrewSlot:
    """MuJoCo addresses of one screw, resolved once, and a view of its row ``k`` of the
    drive's :class:`ScrewTable` (the mutable state: reads and writes go to the table)."""

    table: ScrewTable
    k: int
    body: int
    head_site: int
    geoms: tuple[int, ...]  # collision geoms: socket floor and rim
    depth_q: int
    turn_q: int
    depth_v: int
    turn_v: int
    depth_jnt: int
    tendon: int  # rotor + spindle - turn [rad]
    eq: int  # the hex lock: tendon equality, active while engaged

    placed = _column("placed", bool)
    engaged = _column("engaged", bool)
    slipped = _column("slipped", bool)
    in_contact = _column("in_contact", bool)
    clamp = _column("clamp", float)
    slip_ref = _column("slip_ref", float)
    torque = _column("torque", float)
    axial = _column("axial", float)
    lateral = _column("lateral", float)

    @property
    def wrench(self) -> np.ndarray:
        """Net wrench of the bit on the screw (6,), world axes, torque about the head site
        [N, N m]: a view of the table's row."""
        row: np.ndarray = self.table.wrench[self.k]
        return row
