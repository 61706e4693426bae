"""ContactAdaptiveController: observer + tool compensation + Eqs. (4)-(9) + impedance, per tick.

One :meth:`ContactAdaptiveController.update` per 1 ms tick:

1. τ_ext from the momentum observer on τ_J (:class:`~sim.control.estimator.MomentumObserver`),
   F_ext^E = (J_E J_Eᵀ)⁻¹ J_E τ_ext, the least-squares flange wrench: *about X_E, in X_B*.
2. F_ext^T from the F/T reading minus the drill's weight, *about X_E, in X_B* (and a copy about
   X_C for the tool term).
3. F_H = F_ext^E − LPF(F_ext^T), Eq. (7), *about X_E, in X_B*. LPF: the same first-order low-pass
   (bandwidth K_O) that the observer puts on F_ext^E, so that a contact on the tool (which both
   see) cancels in F_H during transients too; without it a step of F_ext^T would leak into x_d
   (≈ F/(K_O·K_f1·dt) of permanent drift per step). ``match_observer_filter=False`` disables it.
   Timing: τ_J and q̇ at tick k carry the external force of the step k−1 → k, and so does an F/T
   sample computed in mj_step2 and read after mj_step1 (sim.world; checked with MuJoCo 4.0),
   hence ``ft_one_tick_ahead=False`` by default. A world that reads the sensor after mj_forward
   at the new state is one tick ahead: set it True, F_H then uses the filtered F/T of the
   previous tick so that the two still cancel exactly.
4. x_c = x_p ⊕ (x_d + x_q), ẋ_c = ẋ_p + ẋ_d + ẋ_q  (Eqs. (5), (6), (7), (8)), see adaptive.py.
   The tool term gets F_ext^T about X_C through a first-order low-pass (``tool_filter_hz``,
   default 5 Hz): x_q = K_f4 F_ext^T closes an algebraic loop of gain ≈ K_d·K_f4 = 3 through the
   stiff bit-screw contact, unstable on the sampled system without it.
5. τ of the Cartesian impedance at X_C towards (x_c, ẋ_c), Eq. (4), see impedance.py.

``mode="impedance"`` is the baseline of the paper's Fig. 6: the estimators still run (their
wrenches are reported), x_d = x_q = 0 and x_c = x_p; ``kf_B`` is ignored. With F_H = F_T = 0 the
adaptive mode gives bit-identical torques to the impedance mode.

ControlOutput (all in X_B): tau (7,) N·m; x_c Pose of X_C; v_c (6,) = ẋ_c; x_d, x_q, E = x_c − x_p
(6,) [m, rad] (rotation vectors, E = x_d + x_q); F_ext_E, F_ext_T, F_H (6,) wrenches about X_E
(use :func:`~sim.control.estimator.shift_wrench` for another point; the forces do not change).
A ControlOutput's arrays are views of one array, new each tick and never touched again by the
controller.

Steps 1-5 run as one compiled call (``sim.kernels.control.controller_step``), the tool's
inertial gravity term (``tool_inertial``) and the guiding scale (``guide_dq_max``) with them;
the caches refreshed every few ticks (the wrench map, the tool's points, the impedance's Λ, D_d,
N) and the tool's static gravity term are computed before it. The parts' persistent arrays are
views of one workspace that the call takes (:meth:`ContactAdaptiveController.workspace_bound`):
the parts write them in place, never rebind them.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterator
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from sim.control.adaptive import AdaptiveConfig, AdaptiveLaw
from sim.control.estimator import FirstOrderFilter, MomentumObserver, WrenchMap
from sim.control.impedance import CartesianImpedance, ImpedanceConfig
from sim.control.state import Pose, RobotState
from sim.control.tool import Reading, ToolCompensator, ToolParams
from sim.kernels.control import (
    OUT_E,
    OUT_F_E,
    OUT_F_H,
    OUT_F_T,
    OUT_P_C,
    OUT_R_C,
    OUT_SIZE,
    OUT_TAU,
    OUT_V_C,
    OUT_X_D,
    OUT_X_Q,
    W_FIELDS,
    W_OFFSETS,
    W_SIZE,
    controller_step,
)

Vec = NDArray[np.float64]
Mode = Literal["adaptive", "impedance"]


class ControllerConfig(BaseModel):
    """Everything the controller needs; the paper's values as defaults."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    impedance: ImpedanceConfig = ImpedanceConfig()
    adaptive: AdaptiveConfig = AdaptiveConfig()
    tool: ToolParams = ToolParams()
    ft_reading: Reading = "tool_on_sensor"
    observer_gain: float = Field(100.0, gt=0, description="K_O of the momentum observer [rad/s]")
    wrench_refresh_every: int = Field(20, ge=1, description="ticks between (J Jᵀ)⁻¹J refreshes")
    match_observer_filter: bool = Field(
        True, description="low-pass F_ext^T like the observer before forming F_H (Eq. (7))"
    )
    ft_one_tick_ahead: bool = Field(
        False,
        description="True if the F/T sample of tick k already holds the force of the coming step"
        " (state read after mj_forward); False for sim.world (mj_step1/mj_step2: force sensors"
        " are computed in mj_step2, so F/T and τ_J of a tick describe the same, last step)",
    )
    tool_inertial: bool = Field(False, description="also remove the drill's m·a from F_ext^T")
    tool_filter_hz: float = Field(
        5.0,
        gt=0,
        le=159.0,
        description="low-pass of F_ext^T for the tool term of Eq. (8) [Hz]: x_q = K_f4 F_T closes"
        " an algebraic loop through a stiff contact (gain K_d·K_f4 = 3 with the paper's gains),"
        " which stays stable in contact only if that force loop is slower than the bit-screw"
        " contact dynamics (tens of Hz): 5 Hz is stable up to K_f z = 0.005 m/N, 10 Hz only"
        " to 0.003 (cotwin compare)",
    )
    mode: Mode = "adaptive"
    ft_tare_samples: int = Field(
        100,
        ge=0,
        le=10000,
        description="F/T readings averaged at start-up, robot still, to tare the sensor (its"
        " zero offset = mean reading − the tool's modelled weight); 0: no tare",
    )


def _field(start: int, stop: int, doc: str) -> Any:
    """A ControlOutput field: the view ``out[start:stop]`` (a property; typed Any for mypy,
    which types only decorated properties)."""

    def get(self: ControlOutput) -> Vec:
        return self.out[start:stop]

    return property(get, doc=doc)


class ControlOutput:
    """One tick of the controller (see module docstring for frames and reference points).

    A view of the tick's output array ``out`` (OUT_SIZE,), laid out at the OUT_*
    offsets of :mod:`sim.kernels.control`: each field is a view of it, sliced when it is read
    (most ticks read one or two of the nine fields, and building all nine views and the Pose
    every tick cost about 3 µs). The array is new each tick and never written again by the
    controller. :meth:`_replace` gives another output, over a copy, with fields replaced."""

    __slots__ = ("out",)
    FIELDS = ("tau", "x_c", "v_c", "x_d", "x_q", "E", "F_ext_E", "F_ext_T", "F_H")

    def __init__(self, out: Vec) -> None:
        self.out = out

    tau = _field(OUT_TAU, OUT_P_C, "τ (7,) [N·m]")
    v_c = _field(OUT_V_C, OUT_X_D, "ẋ_c (6,) [m/s, rad/s]")
    x_d = _field(OUT_X_D, OUT_X_Q, "x_d (6,) [m, rad]")
    x_q = _field(OUT_X_Q, OUT_E, "x_q (6,) [m, rad]")
    E = _field(OUT_E, OUT_F_E, "E = x_d + x_q (6,) [m, rad]")
    F_ext_E = _field(OUT_F_E, OUT_F_T, "F_ext^E (6,) about X_E, in X_B [N, N·m]")
    F_ext_T = _field(OUT_F_T, OUT_F_H, "F_ext^T (6,) about X_E, in X_B [N, N·m]")
    F_H = _field(OUT_F_H, OUT_SIZE, "F_H (6,) about X_E, in X_B [N, N·m]")

    @property
    def x_c(self) -> Pose:
        """x_c, the commanded pose of X_C (views of the output)."""
        o = self.out
        return Pose(o[OUT_P_C:OUT_R_C], o[OUT_R_C:OUT_V_C].reshape(3, 3))

    def _replace(self, **fields: Any) -> ControlOutput:
        """A new output over a copy of this one's array, the named fields written into it
        (``x_c`` a Pose, the others arrays of their field's size)."""
        o = self.out.copy()
        new = ControlOutput(o)
        for name, value in fields.items():
            if name == "x_c":
                o[OUT_P_C:OUT_R_C] = value.p
                o[OUT_R_C:OUT_V_C] = np.asarray(value.R).ravel()
            elif name in self.FIELDS:
                field, v = getattr(new, name), np.asarray(value, dtype=float)
                if v.shape != field.shape:
                    raise ValueError(f"{name} must have shape {field.shape}, got {v.shape}")
                field[:] = v
            else:
                raise TypeError(f"ControlOutput has no field {name!r}")
        return new


class ContactAdaptiveController:
    """The paper's controller (Fig. 2) as one object; ``mode`` switches to plain impedance."""

    def __init__(self, config: ControllerConfig | None = None, *, dt: float) -> None:
        """``dt``: the control period [s], the model's (``World.dt``, models/cell.xml)."""
        self.config = cfg = config if config is not None else ControllerConfig()
        if not (dt > 0 and cfg.observer_gain * dt < 1.0):
            raise ValueError(f"dt must be > 0 with observer_gain·dt < 1, got dt = {dt}")
        self.dt = dt
        self.observer = MomentumObserver(cfg.observer_gain, dt)
        n_w = cfg.wrench_refresh_every
        self.wrench_map = WrenchMap(n_w, phase=n_w // 2, scale=cfg.observer_gain)
        self.tool = ToolCompensator(cfg.tool, reading=cfg.ft_reading, dt=dt)
        self.law = AdaptiveLaw(cfg.adaptive, dt=dt)
        self.impedance = CartesianImpedance(cfg.impedance, dt=dt)
        # one filter for the 12-vector [F_ext^T about X_E ; about X_C]: the first half with the
        # observer's bandwidth (for F_H), the second with tool_filter_hz (for the tool term)
        bw = np.r_[np.full(6, cfg.observer_gain), np.full(6, 2.0 * math.pi * cfg.tool_filter_hz)]
        self._ft_filter = FirstOrderFilter(12, bw, dt)
        self._lpf_E = self._ft_filter.y[:6]
        self._lpf_C = self._ft_filter.y[6:]
        self._inertial = cfg.tool_inertial
        self._mode: Mode = cfg.mode
        self._bind_every = cfg.impedance.refresh_every
        # F_H from the unfiltered F_ext^T (0), the filter of the last tick (1), or of this one (2)
        self._est_mode = 0 if not cfg.match_observer_filter else 1 if cfg.ft_one_tick_ahead else 2
        self._wmap_current = self.wrench_map.current  # bound once: the per-tick path
        a = cfg.adaptive
        self._lag_lim = np.array([a.guide_lag_max, a.guide_lag_rot_max])  # the anti-windup's
        self._corr = np.zeros(6)  # its correction of the last tick (work buffer)
        self._tick = 0
        self._q_phi = np.zeros(4)
        self._R_phi = np.zeros((3, 3))
        self._zero6 = np.zeros(6)
        #: joint speed limits the human term's guiding scales down against (sim.safety's
        #: guide_scale; the twin sets its reflexes' dq_max) [rad/s]; inf: no scaling
        self.guide_dq_max = np.full(7, np.inf)
        self._W = self._bind_workspace()
        self._ready = False

    def _slots(self) -> Iterator[tuple[Any, str, tuple[int, ...], int]]:
        """Each workspace slot as (owner, attribute name, shape, start in the workspace)."""
        for name, shape, attr in W_FIELDS:
            owner_name, _, field = attr.rpartition(".")
            owner = operator.attrgetter(owner_name)(self) if owner_name else self
            yield owner, field, shape, W_OFFSETS[name]

    def _bind_workspace(self) -> Vec:
        """The workspace of the compiled tick (``sim.kernels.control.W_FIELDS``): each listed
        attribute of the controller's parts is copied into its slot and replaced by a view of
        it, so the parts keep working on their arrays while the tick passes one. The parts
        write these arrays in place, never rebind them (``tests/sim/control`` checks that every
        slot still is its attribute after a run, a tare, a reset and a mode switch); views taken
        of them (the filter's halves, the law's increment rows) are taken again here."""
        W = np.zeros(W_SIZE)
        for owner, field, shape, start in self._slots():
            value = np.asarray(getattr(owner, field), dtype=float)
            if value.shape != shape:
                raise ValueError(f"workspace slot {field}: shape {value.shape}, expected {shape}")
            view = W[start : start + math.prod(shape)].reshape(shape)
            view[...] = value
            setattr(owner, field, view)
        self._lpf_E, self._lpf_C = self._ft_filter.y[:6], self._ft_filter.y[6:]
        self.law._O_inc, self.law._O_prop = self.law._O[0], self.law._O[1]
        return W

    def workspace_bound(self) -> bool:
        """Every workspace attribute still is a view of its slot (none was rebound), in C
        order; and the views taken of them (the filter's halves, the law's rows) are theirs."""
        W = self._W
        for owner, field, shape, start in self._slots():
            a = getattr(owner, field)
            if not (isinstance(a, np.ndarray) and a.base is W and a.shape == shape):
                return False
            # a transposed slot starts where it should but reads in the wrong order
            if not a.flags.c_contiguous or a.ctypes.data != W.ctypes.data + start * W.itemsize:
                return False
        law, y = self.law, self._ft_filter.y
        views = (
            (self._lpf_E, y[:6]), (self._lpf_C, y[6:]), (law._O_inc, law._O[0]),
            (law._O_prop, law._O[1]),
        )  # fmt: skip
        return all(np.shares_memory(a, b) and a.shape == b.shape for a, b in views)

    # ---- mode and reset --------------------------------------------------------------------
    @property
    def mode(self) -> Mode:
        return self._mode

    @mode.setter
    def mode(self, mode: Mode) -> None:
        """Switch between "adaptive" and "impedance"; clears x_d and x_q (a fresh start)."""
        if mode not in ("adaptive", "impedance"):
            raise ValueError(f"unknown mode {mode!r}")
        if mode != self._mode:
            self.law.reset()
        self._mode = mode

    def reset(self, state: RobotState) -> None:
        """Start from ``state``: observer p0, caches, integrals, rate limiter, posture."""
        self.observer.reset(state.M, state.dq)
        self.wrench_map.reset(state.J_E)
        self.tool.reset()
        self.tool.bind_points(state.X_T, state.X_E.p, state.X_C.p)
        self._tick = 1 + self._bind_every // 4  # off the refresh ticks of the other caches
        self._ft_filter.reset()
        self.law.reset()
        self.impedance.reset(state)
        self._ready = True

    @property
    def ft_filtered_tool(self) -> Vec:
        """LPF(F_ext^T) about X_C in X_B (6,) [N, N·m]: the first-order low-pass at
        ``tool_filter_hz`` that the adaptive law's tool term uses (Eq. 8), as of the last
        :meth:`update`. A live view of the filter's state: read it, never write it."""
        return self._lpf_C

    @property
    def tool_filter_hz(self) -> float:
        """The bandwidth of :attr:`ft_filtered_tool` [Hz]."""
        return self.config.tool_filter_hz

    @property
    def tau_ext(self) -> Vec:
        """The observer's current τ_ext (7,) [N·m]."""
        return self.observer.tau_ext

    # ---- per tick --------------------------------------------------------------------------
    def update(
        self,
        state: RobotState,
        x_p: Pose,
        v_p: Vec | None = None,
        kf_B: Vec | None = None,
    ) -> ControlOutput:
        """One tick: planned pose x_p of X_C, its twist v_p (None = 0) and K_f^B (6, 6).

        ``kf_B`` None means K_f = 0 everywhere (same result as zeros, cheaper).
        """
        if not self._ready:
            self.reset(state)
        X_C, X_E = state.X_C, state.X_E
        tool, law, imp = self.tool, self.law, self.impedance
        # the caches refreshed every N ticks: the wrench map (J_E J_Eᵀ)⁻¹J_E, the tool's points,
        # the impedance's Λ, D_d and N
        self._wmap_current(state.J_E)  # refreshes P in its workspace slot when due
        if self._tick % self._bind_every == 0:
            tool.bind_points(state.X_T, X_E.p, X_C.p)
        self._tick += 1
        inertial = self._inertial  # W_T with m (g − a_com): its gv comes from controller_step
        G, gv = (tool._AdA, tool._gv) if inertial else tool.gravity_terms(state.X_T.R, None)
        imp.refresh_if_due(state.M, state.J_C)
        # steps 1-5 in one compiled call (sim.kernels.control.controller_step)
        o = np.empty(OUT_SIZE)
        adaptive = self._mode == "adaptive"
        controller_step(
            state.tau_J, state.M, state.dq, state.bias, state.ft_T, state.X_T.R, X_C.R, X_C.p,
            state.v_C, state.q, state.J_C, state.gravity, self._W, self.dt, G, gv, state.X_T.p,
            inertial, tool._started, self._est_mode, adaptive,
            law._zero66 if kf_B is None else kf_B, kf_B is not None, law.guide_scale, x_p.p,
            x_p.R, self._zero6 if v_p is None else v_p, imp._dtau, o,
        )  # fmt: skip
        if inertial:
            tool._started = True  # the inertial term has a last tick now
        if adaptive:
            law._x_d, law._x_q = o[OUT_X_D:OUT_X_Q], o[OUT_X_Q:OUT_E]
        return ControlOutput(o)
