"""How an S2 drive ends: seated, or failed with a cause (not coupled, cam out, stalled).

:class:`DriveMonitor` watches one S2 attempt, once a tick while the FSM drives, from what the
cell senses: the screw's depth [m] and engagement, the drill's cam-out counter, whether the
stroke has ended, and the seat detector's verdict (clutch slip or stall, ``sim.screw``). A
screw counts as seated only at its full depth (``at_depth``); a stall short of it is a failure.

| verdict      | when                                                                   |
|--------------|------------------------------------------------------------------------|
| seated       | the seat detector fires and the screw is at depth                      |
| stalled      | the seat detector fires short of the depth                             |
| not coupled  | the stroke ended and the bit has not engaged the screw for ``couple_s`` |
| cam out      | more than ``max_cam_outs`` cam-outs short of the depth in one attempt   |
"""

from __future__ import annotations

from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field


class DriveConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    couple_s: float = Field(
        1.0, gt=0, le=30, description="after the stroke, no engagement this long: not coupled [s]"
    )
    max_cam_outs: int = Field(
        8, ge=1, le=1000, description="cam-outs short of the depth that end an attempt"
    )


@dataclass(frozen=True, slots=True)
class Verdict:
    seated: bool
    cause: str  # "seated", "not coupled", "cam out", "stalled"
    message: str


class DriveMonitor:
    """One S2 attempt at a time: :meth:`start`, then :meth:`update` each tick."""

    def __init__(self, cfg: DriveConfig, dt: float) -> None:
        self.cfg = cfg
        self.dt = dt
        self.start(0)

    def start(self, cam_outs: int) -> None:
        """A new attempt; ``cam_outs``: the drill's counter now."""
        self._cam0 = cam_outs
        self._cam_short = 0
        self._last_cam = cam_outs
        self._idle_after_stroke = 0.0
        self.active = True

    def update(
        self,
        depth_m: float,
        length_m: float,
        at_depth: bool,
        engaged: bool,
        cam_outs: int,
        stroke_done: bool,
        detector_fired: bool,
    ) -> Verdict | None:
        """The attempt's verdict this tick, or None while it goes on."""
        if cam_outs > self._last_cam and not at_depth:
            self._cam_short += cam_outs - self._last_cam
        self._last_cam = cam_outs
        if detector_fired:
            if at_depth:
                return Verdict(True, "seated", f"seated at {depth_m * 1e3:.2f} mm")
            return Verdict(
                False,
                "stalled",
                f"stalled at {depth_m * 1e3:.2f} mm of {length_m * 1e3:.1f} mm",
            )
        if self._cam_short > self.cfg.max_cam_outs:
            return Verdict(
                False,
                "cam out",
                f"{self._cam_short} cam-outs at {depth_m * 1e3:.2f} mm of {length_m * 1e3:.1f} mm",
            )
        if stroke_done and not engaged:
            self._idle_after_stroke += self.dt
            if self._idle_after_stroke >= self.cfg.couple_s:
                return Verdict(
                    False,
                    "not coupled",
                    f"the bit did not engage the screw (at {depth_m * 1e3:.2f} mm)",
                )
        else:
            self._idle_after_stroke = 0.0
        return None
