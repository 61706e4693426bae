"""The simulated operator: a human a test, a scenario or the GUI can script.

The operator owns the hand (the mocap body ``operator_hand``, which the skeleton tracker
watches) and the wrench a hand applies to the robot (``World.set_human_wrench``). Actions are
queued and run one after the other, each a small state machine advanced every tick:

- ``PlaceScrew(hole)``: reach over the hole, put the screw in and do the initial thread mating
  (the screw is placed ``mated_depth_m`` deep), hold the hand still on it until vision says the
  hand can be removed (or ``hold_timeout_s``), withdraw.
- ``PressButton(name)``: move the hand onto the coloured marker, rest it there ``dwell_s``, leave.
- ``Couple(hole)``: push the robot at the touch point on the robot side of the F/T sensor (so
  the joint torques see it and the F/T sensor does not: F_H ≠ 0 and the controller's human term
  moves the robot) toward the screw the human *sees* (true position), with a bounded, human-like
  force (spring + minimum effort, capped at ``max_force_n``), until the bit sits in the socket
  and presses the head; then let go. Records the correction it had to make.
- ``Push(point, force, torque, duration)``: a plain wrench for a while (API, GUI pad, 3D drag,
  tests), ramped over ``push_ramp_s`` (a hand's force never steps) from what that hand applied
  before to the new wrench, held for ``duration``, then ramped down. Pushes do not queue: at
  most one per touch point, and a new one replaces the old (a hand pushes one way at a time);
  pushes run beside the queued actions. A push replaces, for its touch point, the coupling's
  wrench while both act.
- The 3D view's hand-guide drag is a spring from the flange to the dragged target
  (:func:`drag_spring_force`: ``DRAG_SPRING_N_PER_M``, capped at ``DRAG_SPRING_MAX_N``), sent
  as short pushes that the next one replaces.

Limits of what a hand may apply through :meth:`Operator.push` (``PUSH_MAX_N``, ``PUSH_MAX_NM``,
``PUSH_MAX_S``) are defined here once: a hard human shove is a few hundred newtons (ISO/TS 15066
gives 140-280 N as transient contact limits for hands and arms).

Units SI, vectors in X_B. The hand's rest pose is beside the table on the operator's side.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal, cast

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from sim.control.state import norm3
from sim.errors import CommandError
from sim.vision.buttons import palm_centre
from sim.vision.skeleton import HandTruth, hand_keypoints, pinch_offset
from sim.world import World

HAND_HOME = np.array([0.95, -0.3, 0.25])
HAND_HOME.setflags(write=False)  # a shared target: the hand's arrays are replaced, never written
PUSH_MAX_N = 300.0  # |force| of one push [N]
PUSH_MAX_NM = 30.0  # |torque| of one push [N·m]
PUSH_MAX_S = 10.0  # duration of one push [s]
DRAG_SPRING_N_PER_M = 400.0  # the 3D view's drag spring [N/m]
DRAG_SPRING_MAX_N = 60.0  # its cap [N]


def drag_spring_force(target: np.ndarray, flange: np.ndarray) -> np.ndarray:
    """The 3D drag: k·(target − flange) [N] in X_B, its magnitude capped at DRAG_SPRING_MAX_N."""
    f = DRAG_SPRING_N_PER_M * (np.asarray(target, float) - np.asarray(flange, float))
    n = float(np.linalg.norm(f))
    if not np.isfinite(n):
        raise CommandError("drag target must be finite", "target")
    if n > DRAG_SPRING_MAX_N:
        f *= DRAG_SPRING_MAX_N / n
    return cast("NDArray[np.float64]", f)


_PALM_OVER = np.array([0.0, 0.0, 0.02])  # the palm's reference point over a marker [m]
_BESIDE_FLANGE = np.array([0.1, 0.0, 0.0])  # where the coupling hand rests, from the flange [m]
FACING = np.array([-1.0, 0.0, 0.0])  # the operator stands at +x and faces the robot
PALM_DOWN = np.array([0.0, 0.0, -1.0])


class OperatorConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    hand_speed_m_s: float = Field(0.5, gt=0, le=3.0)
    hold_timeout_s: float = Field(6.0, gt=0, le=60)
    hold_tremor_m: float = Field(0.0015, ge=0, le=0.02, description="hand tremor std [m]")
    dwell_s: float = Field(1.5, gt=0, le=10, description="time resting on a button marker")
    couple_stiffness_n_m: float = Field(500.0, gt=0, le=5000)
    couple_min_force_n: float = Field(3.0, ge=0, le=20)
    max_force_n: float = Field(20.0, gt=0, le=60, description="bounded human push [N]")
    couple_press_n: float = Field(4.0, ge=0, le=30, description="axial press to seat the bit")
    couple_tolerance_m: float = Field(0.0004, gt=0, le=0.005)
    couple_timeout_s: float = Field(8.0, gt=0, le=60)
    settle_s: float = Field(0.6, ge=0, le=5, description="hold still before letting go [s]")
    push_ramp_s: float = Field(0.1, ge=0, le=1.0, description="rise/fall of a hand's push")


@dataclass
class PlaceScrew:
    hole: int
    phase: str = "reach"
    t0: float = 0.0


@dataclass
class PressButton:
    button: Literal["GO", "REST"]
    phase: str = "reach"
    t0: float = 0.0


@dataclass
class Couple:
    hole: int
    phase: str = "push"
    t0: float = -1.0
    start_tip: np.ndarray | None = None
    hold_p: np.ndarray | None = None
    t_hold: float = 0.0


@dataclass
class Push:
    point: Literal["flange", "tool"]
    force: np.ndarray
    torque: np.ndarray
    duration_s: float
    t0: float = -1.0
    f0: np.ndarray = field(default_factory=lambda: np.zeros(3))  # applied when it began
    m0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    applied_f: np.ndarray = field(default_factory=lambda: np.zeros(3))  # applied now
    applied_m: np.ndarray = field(default_factory=lambda: np.zeros(3))


Action = PlaceScrew | PressButton | Couple


@dataclass
class OperatorLog:
    """What the operator did, for summaries: per hole, the correction applied by coupling [m]."""

    corrections: dict[int, float] = field(default_factory=dict)
    couple_failures: list[int] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)


class Operator:
    """Drives the hand and the human wrench; call :meth:`update` once a tick before World.step."""

    def __init__(self, world: World, config: OperatorConfig | None = None, seed: int = 0) -> None:
        self.world = world
        self.cfg = config or OperatorConfig()
        self.rng = np.random.default_rng(seed + 7919)
        self.queue: deque[Action] = deque()
        #: the active push per touch point (at most one each; a new one replaces it)
        self.pushes: dict[str, Push] = {}
        #: the hand's reference point: the pinch point (closed hand) or the palm centre (open)
        self.hand = HAND_HOME.copy()
        self.hand_open = 1.0
        # the hand's orientation, fixed (read-only: the offsets below are computed from it once)
        self.palm_normal = PALM_DOWN.copy()
        self.fingers = FACING.copy()
        self.palm_normal.setflags(write=False)
        self.fingers.setflags(write=False)
        self.facing = FACING.copy()
        self.root = world.data.mocap_pos[world.torso_mocap].copy() - np.array([0.0, 0.0, 0.2])
        kp = hand_keypoints(HandTruth(np.zeros(3), self.palm_normal, 1.0, self.fingers))
        self._palm_offset = palm_centre(kp)  # wrist → palm centre of the open hand
        self._pinch_offset = pinch_offset(self.palm_normal, self.fingers)  # → the closed's pinch
        self._shown_open = -1.0
        self._hand_mocap = world.data.mocap_pos[world.hand_mocap]  # a view: the hand's body
        self.hand_target = HAND_HOME.copy()
        # (hand, hand_target) as the hand came to rest on that target: while both are still
        # these very arrays (each is replaced, never written in place) it has not moved
        self._rest: tuple[np.ndarray, np.ndarray] | None = None
        self.log = OperatorLog()
        self.detection_ack = False  # set by the twin when vision says "remove your hand"
        self.markers: dict[str, np.ndarray] = {
            "GO": world.data.geom("button_go").xpos.copy(),
            "REST": world.data.geom("button_rest").xpos.copy(),
        }
        self._show_hand()

    # ------------------------------------------------------------------ scripting
    def place_screw(self, hole: int) -> None:
        if not 0 <= hole < self.world.n_holes:
            raise CommandError(f"hole must be in 0..{self.world.n_holes - 1}, got {hole}", "hole")
        self.queue.append(PlaceScrew(hole))

    def press(self, button: Literal["GO", "REST"]) -> None:
        if button not in ("GO", "REST"):
            raise CommandError(f"button must be GO or REST, got {button!r}", "button")
        self.queue.append(PressButton(button))

    def couple(self, hole: int) -> None:
        self.queue.append(Couple(hole))

    def push(
        self,
        point: Literal["flange", "tool"],
        force: np.ndarray,
        torque: np.ndarray | None,
        duration_s: float,
    ) -> None:
        """Apply a wrench (X_B) at a touch point for ``duration_s``, replacing the push that
        point had (the new one ramps from what was applied). Unchecked: callers bound it (the
        twin refuses more than PUSH_MAX_N / PUSH_MAX_NM / PUSH_MAX_S); scenarios may inject an
        impact beyond a hand's force on purpose."""
        old = self.pushes.get(point)
        act = Push(
            point,
            np.asarray(force, float),
            np.zeros(3) if torque is None else np.asarray(torque, float),
            float(duration_s),
        )
        if old is not None:
            act.f0, act.m0 = old.applied_f.copy(), old.applied_m.copy()
        self.pushes[point] = act

    def release(self) -> None:
        """Let go everywhere: no push, no queued action (a reflex, a reset)."""
        self.queue.clear()
        self.pushes.clear()
        self.world.clear_human_wrench()

    @property
    def busy(self) -> bool:
        """A queued action (placing, pressing, coupling) is running; pushes do not count."""
        return bool(self.queue)

    @property
    def current(self) -> Action | None:
        return self.queue[0] if self.queue else None

    # ------------------------------------------------------------------ per tick
    def update(self, t: float, dt: float) -> None:
        if not self.queue and not self.pushes:  # nothing to do (most ticks): the hand goes home
            self.hand_target = HAND_HOME
            self._move_hand(dt)
            return
        act = self.queue[0] if self.queue else None
        done = False
        if isinstance(act, PlaceScrew):
            done = self._place(act, t)
        elif isinstance(act, PressButton):
            done = self._press(act, t)
        elif isinstance(act, Couple):
            done = self._couple(act, t)
        else:
            self.hand_target = HAND_HOME
        if done:
            self.queue.popleft()
        if self.pushes:
            self._apply_pushes(t)
        self._move_hand(dt)

    def _apply_pushes(self, t: float) -> None:
        """Each push: ramp from what it began with to its wrench, hold, ramp down to zero."""
        ramp = self.cfg.push_ramp_s
        for point, p in list(self.pushes.items()):
            if p.t0 < 0:
                p.t0 = t
            el = t - p.t0
            up = min(1.0, el / ramp) if ramp else 1.0
            down = max(0.0, min(1.0, (p.duration_s + ramp - el) / ramp)) if ramp else 1.0
            if el < p.duration_s:
                f = p.f0 + (p.force - p.f0) * up
                m = p.m0 + (p.torque - p.m0) * up
            else:  # down from what was reached at the end of the hold (short pushes too)
                top = min(1.0, p.duration_s / ramp) if ramp else 1.0
                f = (p.f0 + (p.force - p.f0) * top) * down
                m = (p.m0 + (p.torque - p.m0) * top) * down
            p.applied_f, p.applied_m = f, m
            pt: Literal["flange", "tool"] = "flange" if point == "flange" else "tool"
            if el >= p.duration_s + ramp:
                self.world.clear_human_wrench(pt)
                del self.pushes[point]
            else:
                self.world.set_human_wrench(pt, f, m)

    def _move_hand(self, dt: float) -> None:
        rest, shown = self._rest, self._shown_open == self.hand_open
        if rest is not None and rest[0] is self.hand and rest[1] is self.hand_target and shown:
            return  # at rest on the same target (most ticks): no arithmetic at all
        d = self.hand_target - self.hand
        n = math.sqrt(float(d.dot(d)))
        if n == 0.0 and shown:
            self._rest = (self.hand, self.hand_target)
            return  # nothing moved: the mocap body is where it was
        step = self.cfg.hand_speed_m_s * dt
        self.hand = self.hand_target.copy() if n <= step else self.hand + d * (step / n)
        self._show_hand()

    @property
    def wrist(self) -> np.ndarray:
        """Wrist position (ground truth for the skeleton tracker) from the reference point."""
        w: np.ndarray = self.hand - self._wrist_offset()
        return w

    def _wrist_offset(self) -> np.ndarray:
        """Reference point − wrist: the closed hand's pinch point (skeleton.wrist_for_pinch) or
        the open hand's palm centre."""
        return self._pinch_offset if self.hand_open < 0.5 else self._palm_offset

    def _show_hand(self) -> None:
        """Move the hand's mocap body to the wrist of the current hand pose (in place)."""
        self._shown_open = self.hand_open
        np.subtract(self.hand, self._wrist_offset(), out=self._hand_mocap)

    def hand_at_target(self) -> bool:
        return norm3(self.hand_target - self.hand) < 1e-4

    # ------------------------------------------------------------------ actions
    def _place(self, a: PlaceScrew, t: float) -> bool:
        w = self.world
        d, hs = w.data, w.hole_sites[a.hole]
        if a.phase == "reach":
            self.hand_target = d.site_xpos[hs] + d.site_xmat[hs, 2::3] * 0.04  # 4 cm over the hole
            self.hand_open = 0.0  # the screw between thumb and index
            if self.hand_at_target():
                self.world.place_screw(a.hole)
                self.log.events.append((t, f"placed screw in hole {a.hole}"))
                a.phase, a.t0 = "hold", t
                self.detection_ack = False
        elif a.phase == "hold":
            head = d.site_xpos[w.screw_sites[a.hole]]
            # thumb and index on the head's sides; a little tremor, like a real hand held still
            tremor = self.rng.normal(0.0, self.cfg.hold_tremor_m / 4.0, 3)
            self.hand_target = head - d.site_xmat[hs, 2::3] * 0.003 + tremor
            self.hand = self.hand_target.copy()
            self._show_hand()  # set, not moved there: _move_hand sees nothing left to move
            if self.detection_ack or t - a.t0 > self.cfg.hold_timeout_s:
                a.phase = "withdraw"
        elif a.phase == "withdraw":
            self.hand_target = HAND_HOME
            if self.hand_at_target():
                self.hand_open = 1.0
                return True
        return False

    def _press(self, a: PressButton, t: float) -> bool:
        marker = self.markers[a.button]
        if a.phase == "reach":
            self.hand_target = marker + _PALM_OVER  # palm flat on the marker
            if self.hand_at_target():
                a.phase, a.t0 = "dwell", t
        elif a.phase == "dwell":
            if t - a.t0 >= self.cfg.dwell_s:
                a.phase = "leave"
        elif a.phase == "leave":
            self.hand_target = HAND_HOME
            if self.hand_at_target():
                return True
        return False

    def _couple(self, a: Couple, t: float) -> bool:
        """Push at the flange touch point toward the true screw until the bit is in the socket."""
        c, w = self.cfg, self.world
        if a.t0 < 0:
            a.t0 = t
            a.start_tip = w.pose(w.site_C).p.copy()
        d, head = w.data, w.screw_sites[a.hole]
        tip = d.site_xpos[w.site_C]  # views: nothing steps the physics in here
        z = d.site_xmat[head, 2::3]  # the screw's axis (z of X_S)
        rel = tip - d.site_xpos[head]
        along = float(rel.dot(z))
        lateral = rel - along * z
        lat_err = norm3(lateral)
        engaged = w.drive.screws[a.hole].engaged
        self.hand_target = d.site_xpos[w.touch_site["flange"]] + _BESIDE_FLANGE
        in_socket = lat_err < c.couple_tolerance_m and engaged
        if a.phase == "push" and in_socket:
            # the bit is in: hold the robot still there until the controller's human term has
            # taken the push over (F_H falls below its deadband), then let go (no spring-back)
            a.phase, a.hold_p, a.t_hold = "settle", tip.copy(), t
        if a.phase == "settle":
            assert a.hold_p is not None
            v = w.site_velocity(w.site_C)  # felt, not measured: no sensor noise drawn
            force = c.couple_stiffness_n_m * 4 * (a.hold_p - tip) - 40.0 * v - c.couple_press_n * z
            n = norm3(force)
            if n > c.max_force_n:
                force *= c.max_force_n / n
            w.set_human_wrench("flange", force)
            if t - a.t_hold < c.settle_s:
                return False
        if a.phase == "settle" or t - a.t0 > c.couple_timeout_s:
            w.clear_human_wrench("flange")
            ok = a.phase == "settle" and engaged
            if not ok:
                self.log.couple_failures.append(a.hole)
            assert a.start_tip is not None
            self.log.corrections[a.hole] = float(np.linalg.norm(tip - a.start_tip))
            self.log.events.append((t, f"coupled hole {a.hole}: {ok}"))
            return True
        # Lateral: spring toward the axis with a minimum effort; axial: down to the head, then
        # a gentle press so the bit seats in the socket.
        f_lat = -c.couple_stiffness_n_m * lateral
        n = norm3(f_lat)
        if lat_err > c.couple_tolerance_m / 2 and n < c.couple_min_force_n:
            f_lat *= c.couple_min_force_n / max(n, 1e-9)
        if lat_err > 0.002:
            f_ax = -c.couple_stiffness_n_m * (along - 0.004)  # hover 4 mm above while aligning
        else:
            f_ax = -c.couple_stiffness_n_m * along - c.couple_press_n
        f_ax = min(max(f_ax, -c.max_force_n), c.max_force_n)
        force = f_lat + f_ax * z
        n = norm3(force)
        if n > c.max_force_n:
            force *= c.max_force_n / n
        w.set_human_wrench("flange", force)
        return False
