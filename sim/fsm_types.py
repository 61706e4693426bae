"""The screwing FSM's vocabulary (``sim.fsm``): its states and phases, the events it handles
(from vision, the GUI/API, the planner, the drive monitor and the reflexes), what it records of
each, and the outputs the twin and the GUI read. Poses in X_B (``sim.control.state.Pose``).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

from pydantic import BaseModel, ConfigDict

from sim.control.state import Pose
from sim.planner import PlanRequest, check_pose


class FsmState(StrEnum):
    IDLE = "IDLE"
    S1 = "S1"  # go_to_screw
    S2 = "S2"  # insert_screw
    S3 = "S3"  # go_rest
    FAULT = "FAULT"  # a reflex tripped: latched until Recover


class Phase(StrEnum):
    WAITING = "waiting"
    MOVING = "moving"
    COUPLING = "coupling"
    DRIVING = "driving"
    RETRACTING = "retracting"
    STOPPED = "stopped"


class Button(StrEnum):
    GO = "GO"
    REST = "REST"


SOURCES = ("vision", "gui", "api")


@dataclass(frozen=True, slots=True)
class ButtonPressed:
    """BUTTON_GO / BUTTON_REST from the vision virtual buttons, the GUI or the API (all alike);
    ``cmd_id``: the host's id of the command that pressed it (its decision event carries it)."""

    button: Button
    source: str = "api"
    cmd_id: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "button", Button(self.button))
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")


@dataclass(frozen=True, slots=True)
class ScrewDetected:
    """A screw found by vision: frame X_S in X_B (z out of the hole, origin on the head)."""

    screw_id: str
    X_S: Pose

    def __post_init__(self) -> None:
        object.__setattr__(self, "X_S", check_pose(self.X_S, f"X_S of screw {self.screw_id}"))


@dataclass(frozen=True, slots=True)
class TrajectoryDone:
    """The active trajectory ended; ``seq`` (the PlanRequest's) guards against stale ones."""

    seq: int | None = None


@dataclass(frozen=True, slots=True)
class ScrewSeated:
    screw_id: str


@dataclass(frozen=True, slots=True)
class DriveFailed:
    """The S2 drive of ``screw_id`` ended without seating it; ``cause`` says why."""

    screw_id: str
    cause: str


@dataclass(frozen=True, slots=True)
class Fault:
    reason: str


@dataclass(frozen=True, slots=True)
class Recover:
    """Clear a latched fault (the operator's explicit recovery)."""


@dataclass(frozen=True, slots=True)
class LeftRest:
    """The robot was moved away from T_rest while idle (hand guiding): REST must plan home."""


Event = (
    ButtonPressed
    | ScrewDetected
    | TrajectoryDone
    | ScrewSeated
    | DriveFailed
    | Fault
    | Recover
    | LeftRest
)


@dataclass(frozen=True, slots=True)
class QueuedScrew:
    screw_id: str
    X_S: Pose
    partially_driven: bool = False


@dataclass(frozen=True, slots=True)
class FsmRecord:
    """One handled event: accepted (what it did) or ignored (why), before/after state+phase."""

    t: float
    event: Event
    from_state: FsmState
    from_phase: Phase
    to_state: FsmState
    to_phase: Phase
    screw_id: str | None
    accepted: bool
    cause: str
    request: PlanRequest | None = None  # a new motion to plan, issued by this event

    @property
    def changed(self) -> bool:
        return (self.from_state, self.from_phase) != (self.to_state, self.to_phase)


@dataclass(frozen=True, slots=True)
class FsmOutputs:
    """What the twin/GUI needs now. ``request`` is the motion last issued (its plan is active,
    or has ended when ``moving`` is False)."""

    state: FsmState
    phase: Phase
    screw_id: str | None
    request: PlanRequest | None
    moving: bool
    drill_on: bool
    waiting_for_coupling: bool
    at_rest: bool
    instruction: str
    queue: tuple[str, ...]


class FsmConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    auto_next_screw: bool = False  # after a retract with screws left: S1 at once (no GO)
    when_queue_empty: Literal["rest", "stay"] = "rest"  # after the last screw: S3, or IDLE there
    retract_before_rest: bool = True  # REST with the bit in/near the screw: back off first
