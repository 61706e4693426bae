"""Reflexes of the Panda, as libfranka has them: every limit the twin enforces, in one place.

:class:`ReflexMonitor` looks at one tick's measurement and says whether a reflex trips; the
twin then stops the cell (drill off, arm braked in joint space with gravity compensation, FSM
latched in ``FAULT``) until an explicit recover. Each reflex has its own threshold in
:class:`ReflexConfig`, with the Panda's datasheet values as defaults:

| reflex (``cause``)       | trips when                                     | default            |
|--------------------------|------------------------------------------------|--------------------|
| ``non_finite``           | q, q̇, τ or the F/T reading is NaN/inf          |                    |
| ``joint_position_limit`` | a joint would pass its range in the model once | 0 rad past it      |
|                          | braked (q + q̇/ω_brake beyond it)               |                    |
| ``joint_velocity_limit`` | abs(q̇_i) > dq_max_i                            | 2.175 / 2.61 rad/s |
| ``cartesian_speed``      | speed of X_C (bit tip) or X_E (flange) > v_max | 1.7 m/s            |
| ``torque_limit``         | a joint torque sits at its limit too long      | 0.2 s              |
| ``collision``            | a robot/tool geom presses a cell geom (table,  | 60 N               |
|                          | plate, fixtures, buttons, the operator's body) |                    |
| ``ft_range``             | the F/T reading reaches its calibrated range   | sim.ft_sensor      |
| ``estop``                | the operator pressed the emergency stop        |                    |

Before a joint reaches its limit, :func:`joint_limit_torque` gives a soft repulsive torque
(a spring-damper active within ``q_soft_margin_rad`` of the limit) that the twin projects into
the impedance's nullspace, so the task is not disturbed while the posture avoids the limit.

Units SI: rad, rad/s, m/s, N, N·m, s. Joint vectors (7,), wrenches (6,) [force; torque].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from sim.kernels.control import GUIDE_START, GUIDE_STOP
from sim.kernels.control import guide_scale as _guide_scale
from sim.kernels.safety import (
    G_FIELDS,
    G_OFFSETS,
    G_SIZE,
    PEAK_FIELDS,
    REFLEX_CODES,
    arm_guard,
    reflex_scan,
)
from sim.kernels.safety import joint_limit_torque as _joint_limit_torque

Vec = NDArray[np.float64]

#: Panda datasheet: maximum joint velocities [rad/s]
PANDA_DQ_MAX = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
#: Panda datasheet: maximum Cartesian speed of the end effector [m/s]
PANDA_V_MAX = 1.7

FT_AXES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")


def _seven(v: tuple[float, ...], name: str) -> tuple[float, ...]:
    if len(v) != 7 or not all(np.isfinite(x) and x > 0 for x in v):
        raise ValueError(f"{name} must be 7 positive finite numbers, got {v}")
    return v


class ReflexConfig(BaseModel):
    """Reflex thresholds (Panda and Mini45 datasheet values as defaults)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(True, description="False: no reflex trips (tests of raw physics only)")
    dq_max: tuple[float, ...] = Field(PANDA_DQ_MAX, description="joint speed limits [rad/s]")
    v_C_max: float = Field(PANDA_V_MAX, gt=0, le=PANDA_V_MAX, description="bit tip speed [m/s]")
    v_E_max: float = Field(PANDA_V_MAX, gt=0, le=PANDA_V_MAX, description="flange speed [m/s]")
    q_limit_tol_rad: float = Field(
        0.0, ge=0, le=0.05, description="how far past its range a joint may go before the reflex"
    )
    q_soft_margin_rad: float = Field(
        0.15, ge=0, le=0.5, description="width of the soft repulsive zone before a limit [rad]"
    )
    K_limit: float = Field(
        40.0, ge=0, le=200, description="stiffness of the soft joint-limit term [N·m/rad]"
    )
    D_limit: float = Field(4.0, ge=0, le=20, description="damping of the soft term [N·m·s/rad]")
    tau_saturated_s: float = Field(
        0.2, gt=0, le=2.0, description="a joint torque at its limit longer than this trips [s]"
    )
    collision_force_n: float = Field(
        60.0, gt=0, le=500, description="robot/tool on the cell: normal force that trips [N]"
    )
    auto_recover_s: float | None = Field(
        None,
        gt=0,
        le=60,
        description="scripted runs (CLI --set): recover by itself once the braked arm has been"
        " still this long [s], as libfranka's automaticErrorRecovery; None: only an explicit"
        " recover (REST, WS, GUI)",
    )
    brake_omega: float = Field(
        20.0, gt=0, le=100, description="bandwidth of the joint-space brake and hold [rad/s]"
    )

    @field_validator("dq_max")
    @classmethod
    def _dq(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        v = _seven(v, "dq_max")
        if any(a > b for a, b in zip(v, PANDA_DQ_MAX, strict=True)):
            raise ValueError(f"dq_max must be at or below the Panda's {PANDA_DQ_MAX}, got {v}")
        return v


@dataclass(frozen=True)
class Reflex:
    """A tripped reflex: its cause, a sentence, when, and the values that tripped it."""

    cause: str
    message: str
    t: float
    values: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"cause": self.cause, "message": self.message, "t": self.t, "values": self.values}


@dataclass(frozen=True, slots=True)
class CellContact:
    """The hardest robot/tool-on-cell contact of a tick: normal force [N], penetration [m]
    (≥ 0), the two geoms' names; and the deepest penetration among all such contacts."""

    force_n: float = 0.0
    robot_geom: str = ""
    cell_geom: str = ""
    max_penetration_m: float = 0.0


NO_CONTACT = CellContact()


def guide_scale(
    dq: Vec, dq_max: Vec, start: float = GUIDE_START, stop: float = GUIDE_STOP
) -> float:
    """How much of the human's motion the guiding may still add, in [0, 1]: 1 while every
    joint runs below ``start`` of its speed limit, falling linearly to 0 at ``stop``. Near a
    singularity or the workspace boundary a slow Cartesian motion needs fast joints; the human
    term then stops pushing the command further instead of driving the arm into a reflex.
    The controller's tick computes it (``ContactAdaptiveController.guide_dq_max``)."""
    return float(_guide_scale(dq, dq_max, start, stop))


def joint_limit_torque(q: Vec, dq: Vec, q_min: Vec, q_max: Vec, cfg: ReflexConfig) -> Vec | None:
    """Soft repulsion (7,) [N·m] inside ``q_soft_margin_rad`` of a limit; None when no joint is
    near one (the common case: nothing to add). Spring K_limit·(depth into the zone), damping
    D_limit only on the velocity towards the limit."""
    tau = np.empty(q.shape[0])
    inside = _joint_limit_torque(
        q, dq, q_min, q_max, cfg.q_soft_margin_rad, cfg.K_limit, cfg.D_limit, tau
    )
    return tau if inside else None


@dataclass
class Peaks:
    """The closest approach to each threshold since construction: the smallest distance of a
    joint to its limit [rad], the largest |q̇_i|/dq_max_i, speeds of X_C and X_E [m/s], the
    longest run of a saturated joint torque [ticks], the hardest cell contact [N] and the largest
    |F/T|/range (1.0 = saturated) with its axis."""

    q_distance: float = float("inf")
    dq_fraction: float = 0.0
    v_C: float = 0.0
    v_E: float = 0.0
    sat_ticks: int = 0
    contact_n: float = 0.0
    ft_fraction: float = 0.0
    ft_axis: str = ""


class ReflexMonitor:
    """Checks one tick (:meth:`check`) against every threshold; stateful only for the torque
    timer and the joint-limit overshoot remembered at a recover (so that a robot recovered
    slightly past a limit may move back but not further out)."""

    def __init__(
        self, cfg: ReflexConfig, q_min: Vec, q_max: Vec, tau_max: Vec, ft_range: Vec, dt: float
    ):
        """``ft_range``: the F/T sensor's calibrated range (6,) (sim.ft_sensor owns it).

        The thresholds, the allowances and the peaks live in one workspace (:data:`G_FIELDS`)
        that :meth:`guard` passes to its compiled call; the attributes below are views of its
        slots, written in place, never rebound."""
        self.cfg = cfg
        self.dq_max = np.asarray(cfg.dq_max, float)
        self._G = np.zeros(G_SIZE)
        G, off, length = self._G, G_OFFSETS, dict(G_FIELDS)

        def slot(name: str) -> Vec:
            return G[off[name] : off[name] + length[name]]

        self.q_min, self.q_max, self.tau_max = slot("q_min"), slot("q_max"), slot("tau_max")
        self.q_min[:], self.q_max[:], self.tau_max[:] = q_min, q_max, tau_max
        self.ft_range = np.asarray(ft_range, float)
        self._sat_ticks = max(1, round(cfg.tau_saturated_s / dt))
        self._sat_count = np.zeros(7, dtype=np.int64)
        self._q_allow = slot("q_allow")
        self._inv_dq_max = slot("inv_dq_max")
        self._inv_dq_max[:] = 1.0 / self.dq_max
        self._inv_ft_range = slot("inv_ft_range")
        self._inv_ft_range[:] = 1.0 / self.ft_range
        self._tau_trip = slot("tau_trip")
        self._tau_trip[:] = self.tau_max * 0.999
        self._limits = slot("limits")
        self._limits[:] = (cfg.v_C_max, cfg.v_E_max, cfg.collision_force_n)
        # the closest approaches (PEAK_FIELDS), kept by the compiled check
        self._peaks = slot("peaks")
        self._peaks[:] = (math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)
        #: [margin, K_limit, D_limit, min(q_allow) (reset), 1/ω_brake, sat_ticks, enabled]
        self._scal = slot("scal")
        self._scal[:] = (
            cfg.q_soft_margin_rad, cfg.K_limit, cfg.D_limit, 0.0, 1.0 / cfg.brake_omega,
            self._sat_ticks, 1.0 if cfg.enabled else 0.0,
        )  # fmt: skip
        self._rep = np.zeros(7)  # guard's soft joint-limit torque
        self.reset()

    @property
    def peaks(self) -> Peaks:
        """The closest approach to each threshold since construction (a new :class:`Peaks`)."""
        v = dict(zip(PEAK_FIELDS, self._peaks.tolist(), strict=True))
        k = int(v.pop("ft_axis"))
        v["sat_ticks"] = int(v["sat_ticks"])
        return Peaks(**v, ft_axis=FT_AXES[k] if k >= 0 else "")  # type: ignore[arg-type]

    def reset(self, q: Vec | None = None) -> None:
        """Clear the timers; ``q``: the posture at a recover (its overshoot is tolerated)."""
        self._sat_count[:] = 0
        self._q_allow[:] = self.cfg.q_limit_tol_rad
        if q is not None:
            over = np.maximum(self.q_min - q, q - self.q_max)
            np.maximum(self._q_allow, over + 0.005, out=self._q_allow)
        self._scal[3] = self._q_allow.min()  # min(q_allow): the position test's fast path

    def margins(self) -> dict[str, float | str]:
        """How close the run came to each threshold (see :class:`Peaks`), as numbers."""
        p, c = self.peaks, self.cfg
        return {
            "joint_limit_min_distance_rad": p.q_distance,
            "joint_speed_max_fraction": p.dq_fraction,
            "tcp_speed_max_m_s": p.v_C,
            "tcp_speed_limit_m_s": c.v_C_max,
            "flange_speed_max_m_s": p.v_E,
            "flange_speed_limit_m_s": c.v_E_max,
            "torque_at_limit_max_s": p.sat_ticks * c.tau_saturated_s / self._sat_ticks,
            "torque_at_limit_limit_s": c.tau_saturated_s,
            "collision_force_max_n": p.contact_n,
            "collision_force_limit_n": c.collision_force_n,
            "ft_max_fraction_of_range": p.ft_fraction,
            "ft_max_axis": p.ft_axis,
        }

    def check(
        self,
        t: float,
        q: Vec,
        dq: Vec,
        tau_cmd: Vec,
        v_C: float,
        v_E: float,
        ft_saturated: bool,
        ft: Vec,
        contact: CellContact,
    ) -> Reflex | None:
        """The first reflex that trips this tick (in the table's order), or None; updates
        :attr:`peaks`. One compiled pass (:func:`sim.kernels.safety.reflex_scan`)."""
        if not self.cfg.enabled:
            return None
        code, j, lim = reflex_scan(
            q, dq, tau_cmd, ft, ft_saturated, v_C, v_E, contact.force_n, self.q_min, self.q_max,
            self._q_allow, self._scal[3], self._scal[4], self._inv_dq_max, self._tau_trip,
            self._sat_count, self._sat_ticks, self._inv_ft_range, self._limits, self._peaks,
        )  # fmt: skip
        if code == 0:
            return None
        return self._reflex(REFLEX_CODES[code], j, lim, t, q, dq, tau_cmd, v_C, v_E, contact)

    def guard(
        self,
        t: float,
        q: Vec,
        dq: Vec,
        tau: Vec,
        N: Vec,
        J_E: Vec,
        v_C: Vec,
        ft: Vec,
        ft_saturated: bool,
        contact: CellContact,
        tau_cmd: Vec,
    ) -> Reflex | None:
        """Everything between the controller's torque and the motors, one tick: the soft
        joint-limit torque (:func:`joint_limit_torque`) projected through the task's nullspace
        N (7, 7) and added to ``tau``, the sum clipped to ±tau_max into ``tau_cmd`` (7,), then
        :meth:`check` on it with the speeds of X_C (from ``v_C`` (6,)) and X_E (J_E q̇). One
        compiled call (:func:`sim.kernels.safety.arm_guard`); a second, after the projection,
        only while a joint is inside its soft zone. ``tau`` is not written."""
        G, sat, rep = self._G, self._sat_count, self._rep
        code, j, lim, vc, ve = arm_guard(
            q, dq, tau, rep, True, J_E, v_C, ft, ft_saturated, contact.force_n, G, sat, tau_cmd
        )
        if code < 0:  # a joint inside its soft zone: τ + N rep
            tau = tau + N @ rep
            code, j, lim, vc, ve = arm_guard(
                q, dq, tau, rep, False, J_E, v_C, ft, ft_saturated, contact.force_n, G, sat,
                tau_cmd,
            )  # fmt: skip
        if code == 0:
            return None
        return self._reflex(REFLEX_CODES[code], j, lim, t, q, dq, tau_cmd, vc, ve, contact)

    def _reflex(
        self,
        code: str,
        j: int,
        lim: float,
        t: float,
        q: Vec,
        dq: Vec,
        tau_cmd: Vec,
        v_C: float,
        v_E: float,
        contact: CellContact,
    ) -> Reflex:
        """The tripped reflex, with its sentence and values (``j``: the joint or F/T axis)."""
        if code == "non_finite_joint":
            return Reflex("non_finite", "non-finite joint state or torque", t)
        if code == "non_finite_ft":
            return Reflex("non_finite", "non-finite F/T reading", t)
        if code == "joint_position_limit":
            return Reflex(
                "joint_position_limit",
                f"joint {j + 1} at {q[j]:.4f} rad, moving {dq[j]:.3f} rad/s, would pass its "
                f"limit {lim:.4f} rad",
                t,
                {"joint": j + 1, "q_rad": float(q[j]), "dq_rad_s": float(dq[j]),
                 "limit_rad": float(lim)},
            )  # fmt: skip
        if code == "joint_velocity_limit":
            return Reflex(
                "joint_velocity_limit",
                f"joint {j + 1} at {dq[j]:.3f} rad/s over its limit {self.dq_max[j]:.3f} rad/s",
                t,
                {"joint": j + 1, "dq_rad_s": float(dq[j]), "limit_rad_s": float(self.dq_max[j])},
            )
        if code in ("cartesian_speed_C", "cartesian_speed_E"):
            name, v, vmax = (
                ("X_C", v_C, self.cfg.v_C_max)
                if code == "cartesian_speed_C"
                else ("X_E", v_E, self.cfg.v_E_max)
            )
            return Reflex(
                "cartesian_speed",
                f"{name} moves at {v:.3f} m/s, over {vmax:.3f} m/s",
                t,
                {"frame": name, "speed_m_s": float(v), "limit_m_s": float(vmax)},
            )
        if code == "torque_limit":
            return Reflex(
                "torque_limit",
                f"joint {j + 1} held at its torque limit {self.tau_max[j]:.0f} N·m for "
                f"{self.cfg.tau_saturated_s:.2f} s",
                t,
                {"joint": j + 1, "tau_nm": float(tau_cmd[j]), "limit_nm": float(self.tau_max[j])},
            )
        if code == "collision":
            return Reflex(
                "collision",
                f"{contact.robot_geom} hit {contact.cell_geom} with {contact.force_n:.0f} N "
                f"(limit {self.cfg.collision_force_n:.0f} N)",
                t,
                {
                    "robot_geom": contact.robot_geom,
                    "cell_geom": contact.cell_geom,
                    "force_n": float(contact.force_n),
                    "limit_n": float(self.cfg.collision_force_n),
                },
            )
        return Reflex(
            "ft_range",
            f"F/T sensor saturated: {FT_AXES[j]} at its range {self.ft_range[j]:.0f}",
            t,
            {"axis": FT_AXES[j], "range": float(self.ft_range[j])},
        )
