"""Per-screw results of the live twin, as ``GET /api/screws/results`` serves them: a thin
adapter over the twin's own results (``Snapshot.screw_results``, :mod:`sim.screw_results`),
which the sim accumulates at every 1 kHz tick of each S2 drive, not from published frames.

Per placed screw: ``peak_force_raw_n`` [N] max ‖F_ext^T‖ over the driving ticks;
``peak_force_filtered_n`` [N] max ‖LPF(F_ext^T)‖, the controller's own first-order low-pass at
``filter_hz`` (``controller.tool_filter_hz``, 5 Hz by default: the filter of the adaptive law's
tool term, Eq. 8); ``time_to_seat_s`` [s, sim time] first driving tick → seated; ``depth_mm``
[mm]; ``cam_outs``; ``outcome`` (``placed``, ``driving``, ``seated``, ``failed: <cause>``).
``summary.done`` once every placed screw is seated or failed and nothing drives. A reset starts
afresh (a new twin generation)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from pydantic import BaseModel, Field

from server.frames import Frame


class ScrewResult(BaseModel):
    hole: int
    id: str
    outcome: str = Field(description="placed, driving, seated or 'failed: <cause>'")
    peak_force_raw_n: float | None = Field(
        description="max ‖F_ext^T‖ over the 1 kHz driving ticks [N]"
    )
    peak_force_filtered_n: float | None = Field(
        description="max ‖LPF(F_ext^T)‖, the controller's first-order low-pass at filter_hz [N]"
    )
    time_to_seat_s: float | None = Field(description="first driving tick → seated [s, sim time]")
    depth_mm: float = Field(description="thread depth [mm]")
    cam_outs: int = Field(description="cam-outs gained while driving it")
    drive_started_s: float | None = Field(description="sim time of its first driving tick [s]")
    seated_at_s: float | None = Field(description="sim time it seated [s]")


class RunSummary(BaseModel):
    done: bool
    placed: int
    seated: int
    failed: int
    cam_outs: int
    mean_time_to_seat_s: float | None
    max_peak_force_raw_n: float | None
    #: sim time from the first drive to the last seat or failure [s]
    span_s: float | None


class ScrewResultsResponse(BaseModel):
    """The route's body."""

    generation: int
    sim_time_s: float
    filter_hz: float = Field(description="bandwidth of peak_force_filtered_n's low-pass [Hz]")
    screws: list[ScrewResult]
    summary: RunSummary


def results_of(frame: Frame) -> dict[str, Any]:
    """The results of the twin as of ``frame`` (its snapshot's, accumulated per tick)."""
    rec = frame.snapshot.screw_results
    out = ScrewResultsResponse(
        generation=frame.generation,
        sim_time_s=frame.sim_time_s,
        filter_hz=rec.filter_hz,
        screws=[ScrewResult(**asdict(s)) for s in rec.screws],
        summary=RunSummary(**asdict(rec.summary)),
    )
    return out.model_dump()
