"""Where a tick's time goes, by named stage, and how it grows with the screws in the cell.

:func:`stage_profile` wraps the functions that make up :meth:`sim.twin.Twin._tick_once` with
exclusive timers (a stage's own time, without the stages it calls) and runs a representative
stretch: a screw placed and detected, GO, the robot moving to it (S1, a planned trajectory, the
FSM and the operator active). Stages:

* ``world``: measurement (``World.tick_state``: mass matrix, g(q), Jacobians, F/T and torque
  sensors) and the physics step (``World.step`` without the screw model);
* ``screw``: the drill, bit and screw model (``ScrewDrive.apply`` / ``measure``);
* ``estimator``: the estimators' caches refreshed every few ticks (the wrench map, the tool's
  reference points) and the tool's static gravity term (with ``tool_inertial``, the twin's
  default, that term is computed inside the controller's compiled call);
* ``controller``: one compiled call a tick (``sim.kernels.control.controller_step``: the
  tool's inertial gravity term, the momentum observer, F_ext^E, F_ext^T, F_H, the adaptive law
  of Eqs. 5-9 with its guiding scale, the impedance of Eq. 4), the impedance's cached Λ, D_d,
  N and the glue around it;
* ``planner``: sampling the active trajectory; ``fsm``: seat/outcome bookkeeping, FSM events;
* ``operator``: the simulated human; ``vision``: :class:`sim.perception.Perception` (off here,
  as in the headless figure); ``reflexes``: the cell contacts and ``ReflexMonitor.guard``
  (soft joint limits, torque clip, the reflex checks: one compiled call);
* ``rest``: what is left of the tick (the twin's own glue between the stages).

Stage figures: each stage's least over 50 short windows (wall clock: a window that a preemption
fell into is left out, so the stages add up to a little less than the tick). The timers cost
about 0.2-0.4 µs per wrapped call; ``wrapped_us_per_tick`` (the least window) against
``us_per_tick`` (the same stretch unwrapped, CPU time) shows how much. Figures: µs per tick.

:func:`two_screw_stages_us`: the same kind of exclusive timers over a whole ``cotwin run
two-screws`` with vision, the stages as above plus the scenario's own loop.

:func:`tick_us_by_holes`: the plate with 1, 6 (the model's) and 24 holes
(``world.hole_grid``), a screw placed (idle) in every hole, the robot at home: the tick and a
bare ``mj_step`` of the same model.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from sim.config import apply_overrides, load_config
from sim.planner import CartesianTrajectory
from sim.twin import Twin

STAGE_NAMES = (
    "world", "screw", "estimator", "controller", "planner", "fsm", "operator", "vision",
    "reflexes",
)  # fmt: skip


REPEATS = 5


def cpu_us_per_call(fn: Callable[[], object], calls: int, repeats: int = REPEATS) -> float:
    """µs of this process's CPU time per call of ``fn``: the least over ``repeats`` runs of
    ``calls // repeats`` calls each. CPU time, not wall time, and the least of several runs:
    on a loaded machine a run is preempted (wall time) or shares its core's caches (CPU time)
    for part of its length; the quietest run is the figure that holds from one machine to the
    next. A ratio of two such figures from one run is what to compare across runs."""
    n = max(1, calls // repeats)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        for _ in range(n):
            fn()
        best = min(best, time.process_time() - t0)
    return best / n * 1e6


class _Timers:
    """Exclusive timers: each wrapped call adds its time minus its wrapped callees' time."""

    def __init__(self) -> None:
        self.total: dict[str, float] = dict.fromkeys(STAGE_NAMES, 0.0)
        self._child = [0.0]  # time spent in wrapped callees of the running call, a stack

    def wrap(self, stage: str, f: Callable[..., Any]) -> Callable[..., Any]:
        clock, stack, total = time.perf_counter, self._child, self.total

        def timed(*args: Any, **kwargs: Any) -> Any:
            stack.append(0.0)
            t0 = clock()
            try:
                return f(*args, **kwargs)
            finally:
                dt = clock() - t0
                inner = stack.pop()
                total[stage] += dt - inner
                stack[-1] += dt

        return timed


def _s1_twin(cfg_overrides: dict[str, Any] | None = None) -> Twin:
    """A twin with screw 1 placed and detected (vision off), GO pressed: S1 under way."""
    cfg = apply_overrides(load_config(), {"vision.enabled": False, **(cfg_overrides or {})})
    tw = Twin(cfg)
    tw.world.place_screw(1)
    tw.advance(200)
    tw.register_detection(1, tw.world.screw_frame(1), {"hole": 1})
    tw.press("GO")
    tw.advance(100)
    return tw


def stage_profile(ticks: int = 2000) -> dict[str, float]:
    """µs per tick by stage (exclusive), over ``ticks`` ticks of S1 (see module docstring)."""
    plain = _s1_twin()
    plain_us = cpu_us_per_call(plain.advance, ticks)

    tw = _s1_twin()
    tm = _Timers()
    w, c, tool = tw.world, tw.controller, tw.controller.tool
    patches: list[tuple[Any, str, Any, bool]] = []  # (where, name, original, was its own)

    def wrap(obj: Any, name: str, stage: str) -> None:
        own = isinstance(obj, type) or not hasattr(obj, "__dict__") or name in vars(obj)
        patches.append((obj, name, getattr(obj, name), own))
        setattr(obj, name, tm.wrap(stage, getattr(obj, name)))

    for name in ("robot_state", "tick_state", "step", "is_finite"):
        wrap(w, name, "world")
    wrap(w, "cell_contact", "reflexes")
    for name in ("apply", "measure"):
        wrap(w.drive, name, "screw")
    wrap(c, "_wmap_current", "estimator")
    for name in ("inertial_gravity", "gravity_terms", "bind_points"):
        wrap(tool, name, "estimator")
    wrap(c, "update", "controller")
    for name in ("_check_seated", "_fsm"):
        wrap(tw, name, "fsm")
    wrap(tw.operator, "update", "operator")
    wrap(tw.perception, "update", "vision")
    wrap(tw.reflexes, "guard", "reflexes")
    for name in ("sample", "done"):
        wrap(CartesianTrajectory, name, "planner")
    tick = tm.wrap("rest", Twin._tick_once)
    tm.total["rest"] = 0.0
    # The timers read the wall clock (a CPU-time clock costs ~1 µs a read): many short
    # windows, each stage's least over them, leave out the windows a preemption fell into.
    best: dict[str, float] = {}
    windows = 50
    n = max(1, ticks // windows)
    try:
        wrapped = float("inf")
        for _ in range(windows):
            for k in tm.total:
                tm.total[k] = 0.0
            t0 = time.perf_counter()
            for _ in range(n):
                tick(tw)
            wrapped = min(wrapped, time.perf_counter() - t0)
            for k, v in tm.total.items():
                best[k] = min(best.get(k, float("inf")), v)
    finally:
        for obj, name, orig, own in reversed(patches):
            if own:
                setattr(obj, name, orig)
            else:  # an instance attribute shadowing the class's method: remove it
                delattr(obj, name)
    out = {f"{k}_us": v / n * 1e6 for k, v in best.items()}
    out["wrapped_us_per_tick"] = wrapped / n * 1e6
    out["us_per_tick"] = plain_us
    return out


#: the two-screw profile's stages: (class, method) → stage, timed exclusively at class level
#: (the scenario builds its own twin); "scenario" is the scenario's loop outside Twin.advance
TWO_SCREW_STAGES = (
    "world", "screw", "controller", "reflexes", "planner", "fsm", "operator", "vision", "rest",
    "scenario",
)  # fmt: skip


def _two_screw_targets() -> list[tuple[type, str, str]]:
    import sim.control.controller as controller
    import sim.operator as operator
    import sim.perception as perception
    import sim.safety as safety
    import sim.screw.drive as drive
    import sim.twin_core as twin_core
    import sim.world as world

    W, D = world.World, drive.ScrewDrive
    return [
        (W, "tick_state", "world"), (W, "robot_state", "world"), (W, "step", "world"),
        (D, "apply", "screw"), (D, "measure", "screw"), (D, "substeps", "screw"),
        (controller.ContactAdaptiveController, "update", "controller"),
        (safety.ReflexMonitor, "guard", "reflexes"), (W, "cell_contact", "reflexes"),
        (CartesianTrajectory, "sample", "planner"), (CartesianTrajectory, "done", "planner"),
        (twin_core.TwinCore, "_check_seated", "fsm"), (twin_core.TwinCore, "_fsm", "fsm"),
        (operator.Operator, "update", "operator"), (perception.Perception, "update", "vision"),
        (twin_core.TwinCore, "_tick_once", "rest"),
    ]  # fmt: skip


def two_screw_stages_us(
    scenario: Callable[[], dict[str, Any]] | None = None,
) -> dict[str, float]:
    """µs per tick by stage (exclusive, wall clock) over ``cotwin run two-screws --seed 11``
    with vision (or ``scenario``, a callable that runs twins and returns a dict with
    ``sim_time_s``), per tick the twin ran (``ticks``): the stages of
    :data:`TWO_SCREW_STAGES`, ``world`` without the screw model, ``rest`` the twin's own glue
    between them, ``scenario`` the scenario's loop around ``Twin.advance`` (its checks of the
    run); ``wrapped_us_per_tick`` the whole run over its ticks with the timers on. One run, not
    the least of several (a scenario is not repeatable in windows): compare stages within one
    call; the timers cost about 0.2-0.4 µs per wrapped call."""
    from sim.scenarios import two_screws

    run = scenario or (lambda: two_screws.run({}, seed=11))
    tm = _Timers()
    tm.total.update(dict.fromkeys(("rest", "scenario"), 0.0))
    targets = _two_screw_targets()
    patches = [(cls, name, vars(cls)[name]) for cls, name, _ in targets]
    ticks = [0]
    for cls, name, stage in targets:
        timed = tm.wrap(stage, vars(cls)[name])
        if name == "_tick_once":  # and count the ticks

            def counted(self: Any, _timed: Callable[..., Any] = timed) -> Any:
                ticks[0] += 1
                return _timed(self)

            timed = counted
        setattr(cls, name, timed)
    try:
        t0 = time.perf_counter()
        out = tm.wrap("scenario", run)()
        wall = time.perf_counter() - t0
    finally:
        for cls, name, orig in patches:
            setattr(cls, name, orig)
    n = max(1, ticks[0])
    res = {f"{k}_us": tm.total[k] / n * 1e6 for k in TWO_SCREW_STAGES}
    res["wrapped_us_per_tick"] = wall / n * 1e6
    res["ticks"] = float(ticks[0])
    res["sim_time_s"] = float(out["sim_time_s"])
    return res


def _idle_cell(hole_grid: tuple[int, int] | None) -> Twin:
    over: dict[str, Any] = {"vision.enabled": False}
    if hole_grid is not None:
        over["world.hole_grid"] = list(hole_grid)
    tw = Twin(apply_overrides(load_config(), over))
    for i in range(tw.world.n_holes):
        tw.world.place_screw(i)
    tw.advance(200)
    return tw


def tick_us_by_holes(ticks: int = 2000) -> dict[str, dict[str, float]]:
    """{holes: µs per tick} and {holes: µs per bare mj_step}, a screw idle in every hole."""
    tick: dict[str, float] = {}
    bare: dict[str, float] = {}
    for grid in ((1, 1), None, (4, 6)):
        tw = _idle_cell(grid)
        key = str(tw.world.n_holes)
        tick[key] = cpu_us_per_call(tw.advance, ticks)
        m, d = tw.world.model, tw.world.data
        bare[key] = cpu_us_per_call(lambda m=m, d=d: mujoco.mj_step(m, d), ticks)
    return {"tick_us_by_holes": tick, "bare_step_us_by_holes": bare}


def twin_build_ms(repeats: int = 5) -> dict[str, float]:
    """CPU ms to build a cell (``Twin(config)``: the model, the controller, the operator and,
    with vision on, the two cameras and the button board found in a first frame): what a
    server reset and every run of a sweep pay before their first tick. Least of ``repeats``,
    after one build that loads the kernels."""
    out: dict[str, float] = {}
    for key, over in (("vision", {}), ("no_vision", {"vision.enabled": False})):
        cfg = apply_overrides(load_config(), over)
        Twin(cfg)
        best = float("inf")
        for seed in range(repeats):  # a new seed each: a sweep over seeds
            t0 = time.process_time()
            Twin(cfg, seed)
            best = min(best, time.process_time() - t0)
        out[key] = best * 1e3
    return out


def detection_figures(seed: int = 0) -> dict[str, Any]:
    """``cotwin run two-screws`` with vision on: its real-time factor and the wall time of each
    screw detection (``Perception._capture``: headless, the job runs there, inline: depth frames
    + point-cloud fit) [ms]."""
    import sim.perception
    from sim.scenarios import two_screws

    times: list[float] = []
    orig = sim.perception.Perception._capture

    def timed(self: Any, *args: Any) -> Any:
        t0 = time.process_time()  # CPU time of the detection (see cpu_us_per_call)
        try:
            return orig(self, *args)
        finally:
            times.append((time.process_time() - t0) * 1e3)

    sim.perception.Perception._capture = timed  # type: ignore[method-assign]
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        res = two_screws.run(seed=seed)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        sim.perception.Perception._capture = orig  # type: ignore[method-assign]
    errs = [s["detection_error_mm"] for s in res["screws"]]
    return {
        "rtf_two_screws_vision": res["sim_time_s"] / wall,
        "rtf_two_screws_vision_cpu": res["sim_time_s"] / cpu,  # the same on CPU time
        "two_screws_success": res["success"],
        "detection_ms": {
            "p50": float(np.median(times)) if times else None,
            "max": max(times) if times else None,
            "n": len(times),
        },
        "detection_error_mm_max": max(e for e in errs if e is not None) if errs else None,
        "normal_error_deg_max": max(
            s["normal_error_deg"] for s in res["screws"] if s["normal_error_deg"] is not None
        ),
    }
