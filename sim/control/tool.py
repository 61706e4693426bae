"""F_ext^T from the F/T sensor: the drill's weight (and inertia) removed from the reading.

Frames: X_B base, X_E flange, X_T F/T sensor, X_C bit tip; wrenches [force (3) N; moment
(3) N·m].

Tool compensation, sign convention (constructor argument ``reading``):
  * "tool_on_sensor" (default, RobotState's convention): ft_T is the wrench the tool exerts on
    the sensor, in X_T at X_T. At rest it is the tool's weight [m R_TBᵀ g_B; c × m R_TBᵀ g_B].
  * "sensor_on_tool": the opposite sign. MuJoCo's <force>/<torque> sensors on a site of the tool
    body report this one (checked: a hanging 1.3 kg tool reads +12.75 N along +z of X_B).
  F_ext^T = s·ft_T − W_T, s = ±1, W_T the tool's weight (and optionally inertial) wrench, is the
  external wrench acting ON the tool (screw on the bit, or a hand on the drill), in X_T at X_T:
  ≈ 0 at rest without contact, +f for a force f pushing on the tool. With ``a_com_B`` the
  translational inertial term is removed too (W uses m (g − a) instead of m g); the rotational
  inertia of the tool (I α + ω × I ω) is neglected (ToolParams has no inertia tensor).
"""

from __future__ import annotations

from typing import Literal, cast

import mujoco
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from sim.control.estimator import FirstOrderFilter
from sim.control.state import Pose
from sim.kernels.control import tool_gravity_inertial, tool_two

Vec = NDArray[np.float64]

G_BASE = np.array([0.0, 0.0, -9.81])  # gravity in X_B [m/s²]
_dot, _sub, _add, _copyto = np.dot, np.subtract, np.add, np.copyto
Reading = Literal["tool_on_sensor", "sensor_on_tool"]


# --------------------------------------------------------------------------------------------
# tool (drill) compensation for the F/T sensor
# --------------------------------------------------------------------------------------------


class ToolParams(BaseModel):
    """The tool hanging on the F/T sensor: mass and centre of mass in X_T."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mass_kg: float = Field(1.3, ge=0, description="tool mass behind the sensor [kg]")
    com_T: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.06), description="centre of mass in X_T [m]"
    )

    @field_validator("com_T")
    @classmethod
    def _finite(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(np.isfinite(v)):
            raise ValueError("com_T must be finite")
        return v


class ToolCompensator:
    """Raw F/T reading (X_T) -> F_ext^T, the external wrench on the tool (see module doc)."""

    def __init__(
        self,
        params: ToolParams | None = None,
        *,
        reading: Reading = "tool_on_sensor",
        gravity: Vec = G_BASE,
        dt: float = 0.001,
        accel_bandwidth: float = 200.0,
    ) -> None:
        self.params = p = params if params is not None else ToolParams()
        if reading not in ("tool_on_sensor", "sensor_on_tool"):
            raise ValueError(f"unknown F/T reading convention {reading!r}")
        self.reading: Reading = reading
        self.sign = 1.0 if reading == "tool_on_sensor" else -1.0
        self.gravity = np.array(gravity, dtype=float)
        self.dt = dt
        c = np.array(p.com_T)
        skew = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        # wrench at X_T of a force m·a_T acting at the COM: A @ a_T, A (6, 3)
        self._A = p.mass_kg * np.vstack((np.eye(3), skew))
        self._com = c
        self._acc = FirstOrderFilter(3, accel_bandwidth, dt)
        self._v_prev = np.zeros(3)  # v_com of the last tick
        self._started = False  # com_acceleration has a last tick
        self._gv = np.zeros(3)
        # gravity along z of X_B only (the usual case): W_T = (g_z A) @ R_TB[2, :]
        self._gz_only = bool(self.gravity[0] == 0.0 and self.gravity[1] == 0.0)
        self._A_gz = self._A * self.gravity[2]
        self._W = np.zeros(6)
        self._gT = np.zeros(3)
        self._FT = np.zeros(6)
        self._FT2 = self._FT.reshape(2, 3)
        self._r = np.zeros(3)
        self._m = np.zeros(3)
        # two-point fast path (bind_points / external_two)
        self._Ad12 = np.vstack((np.eye(6), np.eye(6)))
        self._S12 = self.sign * self._Ad12
        self._G12 = self._Ad12 @ self._A_gz
        self._AdA = self._Ad12 @ self._A
        self._F12T = np.zeros(12)
        self._F12B = np.zeros(12)
        #: the sensor's zero offset found at start-up (X_T, 6,), taken off every reading
        self._tare = np.zeros(6)
        self._ft_tared = np.zeros(6)

    def weight_wrench_T(self, R_T_B: Vec, a_com_B: Vec | None = None) -> Vec:
        """Tool-on-sensor wrench of the unloaded tool (6,) in X_T at X_T: A R_TBᵀ (g − a).

        That is what a perfect sensor reads at rest in the "tool_on_sensor" convention.
        """
        if a_com_B is None and self._gz_only:
            return cast(
                "NDArray[np.float64]", self._A_gz @ R_T_B[2]
            )  # same operations as external_at: exact cancellation
        g = self.gravity if a_com_B is None else self.gravity - a_com_B
        return self._A @ (R_T_B.T @ g)

    def external_T(self, ft_T: Vec, R_T_B: Vec, a_com_B: Vec | None = None) -> Vec:
        """F_ext^T in X_T at X_T (6,): s·(ft_T − tare) − W_T."""
        ft = np.asarray(ft_T, dtype=float) - self.tare
        return self.sign * ft - self.weight_wrench_T(R_T_B, a_com_B)

    @property
    def tare(self) -> Vec:
        """The sensor's zero offset (6,) [N, N·m] subtracted from each reading (a live view)."""
        return self._tare

    @tare.setter
    def tare(self, value: Vec) -> None:
        """Set in place: the array is a slot of the controller's workspace (its compiled tick
        reads it there), so it is written, never replaced."""
        self._tare[:] = value

    def tare_from(self, readings: Vec, R_T_B: Vec) -> Vec:
        """Tare the sensor as a cell does at start-up, robot still and nothing touching the
        tool: the zero offset = mean reading (n, 6) − the tool's modelled weight wrench (the
        sensor's true value is never used). Returns and keeps it in :attr:`tare`."""
        mean = np.asarray(readings, dtype=float).mean(axis=0)
        self.tare = mean - self.sign * self.weight_wrench_T(R_T_B)
        return self.tare.copy()

    def external_at(
        self, ft_T: Vec, X_T: Pose, p_ref: Vec, a_com_B: Vec | None = None, out: Vec | None = None
    ) -> Vec:
        """F_ext^T resolved in X_B, moment about ``p_ref`` (e.g. X_E.p or X_C.p) (6,).

        Per-tick path: no allocation when ``out`` (6,) is given.
        """
        F = np.empty(6) if out is None else out
        self._to_base(ft_T, X_T.R, a_com_B, F)
        _sub(X_T.p, p_ref, self._r)
        mujoco.mju_cross(self._m, self._r, F[:3])  # moment about p_ref
        F[3:] += self._m
        return F

    def bind_points(self, X_T: Pose, p_a: Vec, p_b: Vec) -> None:
        """Fix two reference points for :meth:`external_two` as offsets in X_T coordinates.

        r = R_TBᵀ (p_T − p): on the cell X_T, X_E and X_C are rigidly attached (sensor bolted to
        the flange, bit tip on the drill axis), so these offsets are constant; the controller
        re-binds them from the measured poses every refresh period anyway.
        """
        R = X_T.R
        Ad = self._Ad12
        for i, p in enumerate((p_a, p_b)):
            r0, r1, r2 = (R.T @ (X_T.p - p)).tolist()
            o = 6 * i + 3  # moment rows: m + r × f
            Ad[o, 1], Ad[o, 2] = -r2, r1
            Ad[o + 1, 0], Ad[o + 1, 2] = r2, -r0
            Ad[o + 2, 0], Ad[o + 2, 1] = -r1, r0
        np.multiply(Ad, self.sign, out=self._S12)
        _dot(Ad, self._A_gz, self._G12)
        _dot(Ad, self._A, self._AdA)  # the inertial path's Ad A, once per binding

    def external_two(self, ft_T: Vec, R_T_B: Vec, a_com_B: Vec | None = None) -> Vec:
        """[F_ext^T about p_a ; F_ext^T about p_b] (12,) in X_B, for the points of
        :meth:`bind_points` (internal buffer). Four small matrix products per tick."""
        G, gv = self.gravity_terms(R_T_B, a_com_B)
        tool_two(ft_T, self.tare, self._S12, G, gv, R_T_B, self._F12T, self._F12B)
        return self._F12B

    def gravity_terms(self, R_T_B: Vec, a_com_B: Vec | None) -> tuple[Vec, Vec]:
        """(G, gv) with Ad W_T = G gv (12,) for :meth:`external_two`: (Ad A g_z, R_TB[2]) for
        gravity along z of X_B, else (Ad A, R_TBᵀ (g − a))."""
        if a_com_B is None and self._gz_only:
            return self._G12, R_T_B[2]
        g = self.gravity if a_com_B is None else self.gravity - a_com_B
        return self._AdA, R_T_B.T @ g

    def _to_base(self, ft_T: Vec, R: Vec, a_com_B: Vec | None, F: Vec) -> None:
        """F = rotate(s·(ft_T − tare) − W_T) into X_B, still about the sensor origin."""
        ft_T = _sub(ft_T, self.tare, self._ft_tared)
        W = self._W
        if a_com_B is None and self._gz_only:
            _dot(self._A_gz, R[2], W)
        else:
            g = self.gravity if a_com_B is None else self.gravity - a_com_B
            _dot(R.T, g, self._gT)
            _dot(self._A, self._gT, W)
        FT = self._FT
        if self.sign == 1.0:
            _sub(ft_T, W, FT)
        else:
            _add(ft_T, W, FT)
            np.negative(FT, FT)
        _dot(self._FT2, R.T, F.reshape(2, 3))  # [R f; R m]

    def com_acceleration(self, X_T: Pose, X_C: Pose, v_C: Vec) -> Vec:
        """Low-passed finite-difference acceleration of the tool COM in X_B (3,) [m/s²]
        (zero on the first call); v_com = v_C + ω × (p_com − p_C). A new array."""
        self.inertial_gravity(X_T, X_C, v_C)
        return self._acc.y.copy() if self._started else np.zeros(3)

    def inertial_gravity(self, X_T: Pose, X_C: Pose, v_C: Vec) -> tuple[Vec, Vec]:
        """One tick of :meth:`com_acceleration`; returns (G, gv) = (Ad A, R_TBᵀ (g − a_com)),
        the inertial form of :meth:`gravity_terms` (gv an internal buffer)."""
        tool_gravity_inertial(
            v_C, X_T.p, X_T.R, self._com, X_C.p, self._v_prev, self._started, self.dt,
            self._acc.y, self._acc.alpha, self.gravity, self._gv,
        )  # fmt: skip
        self._started = True
        return self._AdA, self._gv

    def reset(self) -> None:
        self._started = False
        self._acc.reset()


def infer_reading(ft_T_at_rest: Vec, R_T_B: Vec, params: ToolParams) -> Reading:
    """Which convention a reading of the unloaded tool at rest follows (for a sign check)."""
    W = ToolCompensator(params).weight_wrench_T(R_T_B)
    f = np.asarray(ft_T_at_rest, dtype=float)[:3]
    return "tool_on_sensor" if float(f @ W[:3]) >= 0.0 else "sensor_on_tool"
