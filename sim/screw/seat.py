"""Seating detection from what the cell can sense (clutch slip, or a stall), not from a timer.

Depths in metres along the screw's insertion axis, times in seconds.
"""

from __future__ import annotations


class SeatDetector:
    """Tells that the screw has seated from what the cell can sense, not from a timer.

    Either the drill's clutch slips while the bit is engaged for ``slip_s``, or the screw has
    stalled (advanced less than ``stall_m`` over ``window_s``) with the drill running after the
    bit has driven it (engaged, and 0.5 mm of advance since the drill started): a seated screw
    that makes the bit ratchet out of the socket stalls too. Feed it once a tick with the
    screw's depth.
    """

    def __init__(
        self, dt: float, slip_s: float = 0.05, window_s: float = 0.2, stall_m: float = 1e-4
    ) -> None:
        self.dt = dt
        self.slip_ticks = max(1, round(slip_s / dt))
        self.window = max(2, round(window_s / dt))
        self.stall_m = stall_m
        self.min_advance_m = 5e-4
        self._fresh = False
        self.reset()

    def reset(self) -> None:
        if self._fresh:
            return  # nothing fed since the last reset (every tick outside S2 driving)
        self._fresh = True
        self._slip = 0
        self._engaged_once = False
        self._along: list[float] = []
        self._start: float | None = None

    def update(self, depth_m: float, drill_on: bool, engaged: bool, clutch_slipping: bool) -> bool:
        """``depth_m``: the screw's depth in its hole [m]."""
        self._fresh = False
        if not drill_on:
            self._slip = 0
            self._along.clear()
            return False
        if self._start is None:
            self._start = depth_m
        # "has driven it": engaged, and the screw advanced since the drill started (a drill
        # spinning up below the run-down torque does not count as a stall)
        self._engaged_once |= engaged and depth_m - self._start > self.min_advance_m
        self._slip = self._slip + 1 if (clutch_slipping and engaged) else 0
        self._along.append(depth_m)
        if len(self._along) > self.window:
            del self._along[0]
        stalled = (
            self._engaged_once
            and len(self._along) == self.window
            and abs(self._along[0] - self._along[-1]) < self.stall_m
        )
        return self._slip >= self.slip_ticks or stalled
