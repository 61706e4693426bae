"""Per-screw results, accumulated in the sim at every 1 kHz control tick (not from frames).

:class:`ScrewResults` is fed by the twin's tick (``sim.twin_core``, next to the S2 outcome):
:meth:`~ScrewResults.start` when an S2 attempt begins (FSM S2, phase ``driving``, for the
current screw), :meth:`~ScrewResults.tick` once per tick of it (a few float compares and
assignments, no array allocated), :meth:`~ScrewResults.end` with its verdict (``sim.outcome``)
or :meth:`~ScrewResults.interrupt` when the FSM leaves driving without one (REST, a fault).
A reset builds a new one (``TwinCore._build``): the results start afresh.

Per placed screw, over its attempts (:class:`ScrewResultRecord`):

* ``peak_force_raw_n`` [N]: max over the driving ticks of ‖F_ext^T‖, the force part of the
  controller's output ``F_ext_T`` of that tick (the F/T estimate, drill weight removed, about
  X_E in X_B; the force is the same about any point);
* ``peak_force_filtered_n`` [N]: max of ‖LPF(F_ext^T)‖, the controller's own first-order
  low-pass of F_ext^T at ``controller.tool_filter_hz`` (5 Hz by default): the filter state the
  adaptive law's tool term uses (x_q = K_f4 LPF(F_ext^T), Eq. 8), read from
  ``ContactAdaptiveController.ft_filtered_tool`` (never rebuilt from F_ext^E − F_H);
* ``time_to_seat_s`` [s, sim time]: from the first driving tick to the tick it seated;
* ``depth_mm`` [mm]: the screw's thread depth now (final once seated: a seated screw stays);
* ``cam_outs``: the drill's cam-out count gained while driving this screw;
* ``outcome``: ``placed`` (not driven yet), ``driving``, ``seated`` or ``failed: <cause>``
  (``sim.outcome``'s cause, or ``interrupted`` when the FSM left driving without a verdict).

:func:`summary` gives the run summary: ``done`` once every placed screw is seated or failed and
nothing drives.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class ScrewResultRecord:
    """One placed screw's result (see the module docstring for units)."""

    hole: int
    id: str  #: ``screw-<hole>``
    outcome: str  #: placed, driving, seated or ``failed: <cause>``
    peak_force_raw_n: float | None  #: max ‖F_ext^T‖ over the driving ticks [N]
    peak_force_filtered_n: float | None  #: max ‖LPF(F_ext^T)‖ at the tool filter [N]
    time_to_seat_s: float | None  #: first driving tick → seated [s]
    depth_mm: float  #: thread depth [mm]
    cam_outs: int  #: cam-outs gained while driving it
    drive_started_s: float | None  #: sim time of its first driving tick [s]
    seated_at_s: float | None  #: sim time it seated [s]


@dataclass(frozen=True, slots=True)
class RunSummaryRecord:
    done: bool  #: every placed screw seated or failed, nothing driving
    placed: int
    seated: int
    failed: int
    cam_outs: int
    mean_time_to_seat_s: float | None  #: [s]
    max_peak_force_raw_n: float | None  #: [N]
    span_s: float | None  #: first drive → last seat or failure [s, sim time]


@dataclass(frozen=True, slots=True)
class ScrewResultsRecord:
    """What the twin's snapshot carries: the placed screws' results, in hole order."""

    screws: tuple[ScrewResultRecord, ...]
    summary: RunSummaryRecord
    filter_hz: float  #: bandwidth of the filtered peak's low-pass [Hz]


class _Acc:
    __slots__ = (
        "cam0",
        "cam_done",
        "cam_now",
        "filt2",
        "hole",
        "id",
        "outcome",
        "raw2",
        "t_end",
        "t_seated",
        "t_start",
    )  # fmt: skip

    def __init__(self, hole: int, sid: str) -> None:
        self.hole, self.id = hole, sid
        self.outcome = "placed"
        self.raw2 = self.filt2 = -1.0  # squared peaks; < 0: none yet
        self.t_start: float | None = None
        self.t_seated: float | None = None
        self.t_end: float | None = None
        self.cam_done = 0  # cam-outs of the finished attempts
        self.cam0 = self.cam_now = 0  # the drill's counter at the attempt's start / now

    def cam_outs(self, active: bool) -> int:
        return self.cam_done + (self.cam_now - self.cam0 if active else 0)


class ScrewResults:
    """The accumulators of one twin generation (see the module docstring)."""

    def __init__(self) -> None:
        self._acc: dict[str, _Acc] = {}
        self._cur: _Acc | None = None  # the attempt now driving

    @property
    def driving(self) -> str | None:
        """The screw of the attempt now driving, if any."""
        return self._cur.id if self._cur is not None else None

    def start(self, screw_id: str, hole: int, t: float, cam_outs: int) -> None:
        """An S2 attempt on ``screw_id`` begins at sim time ``t`` [s]; ``cam_outs``: the
        drill's counter now. An attempt still open (no verdict) is closed as interrupted."""
        if self._cur is not None:
            self.interrupt(t)
        a = self._acc.get(screw_id)
        if a is None:
            a = self._acc[screw_id] = _Acc(hole, screw_id)
        if a.t_start is None:
            a.t_start = t
        if a.t_seated is None:
            a.outcome = "driving"
        a.cam0 = a.cam_now = cam_outs
        self._cur = a

    def tick(self, F_T: NDArray[np.float64], F_lpf: NDArray[np.float64], cam_outs: int) -> None:
        """One driving tick: ``F_T`` the controller's F_ext^T (6: force first) [N], ``F_lpf``
        its low-passed F_ext^T (6) [N] (their force parts are read), the drill's counter."""
        a = self._cur
        if a is None:
            return
        v = F_T.tolist()
        s = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if s > a.raw2:
            a.raw2 = s
        v = F_lpf.tolist()
        s = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if s > a.filt2:
            a.filt2 = s
        a.cam_now = cam_outs

    def end(self, t: float, seated: bool, cause: str = "") -> None:
        """The attempt's verdict at sim time ``t`` [s]: seated, or failed with ``cause``."""
        a = self._cur
        if a is None:
            return
        self._cur = None
        a.cam_done = a.cam_outs(True)
        if seated:
            if a.t_seated is None:
                a.t_seated = t
            a.outcome = "seated"
        elif a.t_seated is None:
            a.outcome = f"failed: {cause or 'not seated'}"
        a.t_end = t

    def interrupt(self, t: float) -> None:
        """The FSM left driving without a verdict (REST, a fault): the attempt failed."""
        self.end(t, False, "interrupted")

    def record(self, placed: Iterable[tuple[int, float]], filter_hz: float) -> ScrewResultsRecord:
        """The results of the placed screws ``(hole, depth [m])``, in hole order."""
        out = []
        for hole, depth_m in sorted(placed):
            sid = f"screw-{hole}"
            a = self._acc.get(sid)
            if a is None:
                out.append(ScrewResultRecord(hole, sid, "placed", None, None, None,
                                             depth_m * 1e3, 0, None, None))  # fmt: skip
                continue
            tts = None
            if a.t_seated is not None and a.t_start is not None:
                tts = a.t_seated - a.t_start
            active = a is self._cur
            out.append(
                ScrewResultRecord(
                    hole=hole,
                    id=sid,
                    outcome=a.outcome,
                    peak_force_raw_n=math.sqrt(a.raw2) if a.raw2 >= 0 else None,
                    peak_force_filtered_n=math.sqrt(a.filt2) if a.filt2 >= 0 else None,
                    time_to_seat_s=tts,
                    depth_mm=depth_m * 1e3,
                    cam_outs=a.cam_outs(active),
                    drive_started_s=a.t_start,
                    seated_at_s=a.t_seated,
                )
            )
        screws = tuple(out)
        return ScrewResultsRecord(
            screws, summary(screws, self._cur is not None, self.span()), filter_hz
        )

    def span(self) -> float | None:
        """First drive → last seat or failure [s], over every screw driven."""
        starts = [a.t_start for a in self._acc.values() if a.t_start is not None]
        ends = [a.t_end for a in self._acc.values() if a.t_end is not None]
        return max(ends) - min(starts) if starts and ends else None


def summary(
    screws: tuple[ScrewResultRecord, ...], driving: bool, span_s: float | None = None
) -> RunSummaryRecord:
    """The run summary of ``screws``; ``driving``: an attempt is open now; ``span_s``: first
    drive → last seat or failure [s]."""
    seated = [s for s in screws if s.outcome == "seated"]
    failed = [s for s in screws if s.outcome.startswith("failed")]
    times = [s.time_to_seat_s for s in seated if s.time_to_seat_s is not None]
    peaks = [s.peak_force_raw_n for s in screws if s.peak_force_raw_n is not None]
    return RunSummaryRecord(
        done=bool(screws) and len(seated) + len(failed) == len(screws) and not driving,
        placed=len(screws),
        seated=len(seated),
        failed=len(failed),
        cam_outs=sum(s.cam_outs for s in screws),
        mean_time_to_seat_s=sum(times) / len(times) if times else None,
        max_peak_force_raw_n=max(peaks) if peaks else None,
        span_s=span_s,
    )


EMPTY = ScrewResultsRecord((), summary((), False), 0.0)
