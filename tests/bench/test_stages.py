"""The benchmark's own bookkeeping (not its figures): every stage of the tick profile finds the
functions it times, so that a renamed or moved function shows up here and not as a silent 0 µs
stage in ``make bench``."""

from __future__ import annotations

from bench.run import STAGES, tick_profile
from bench.stages import STAGE_NAMES, stage_profile


def test_every_stage_of_the_tick_is_timed() -> None:
    out = stage_profile(ticks=100)
    assert set(out) == {f"{s}_us" for s in (*STAGE_NAMES, "rest")} | {
        "wrapped_us_per_tick",
        "us_per_tick",
    }
    # vision is off in this stretch (as in the headless figure): its hook runs but does nothing
    timed = [s for s in STAGE_NAMES if s != "vision"]
    assert all(out[f"{s}_us"] > 0.0 for s in timed), out
    assert sum(out[f"{s}_us"] for s in STAGE_NAMES) < out["wrapped_us_per_tick"]


def test_every_profiled_function_is_found() -> None:
    shares = tick_profile(ticks=100)
    assert all(shares[f"{name}_share"] > 0.0 for name in STAGES), shares
    assert sum(shares.values()) <= 1.0 + 1e-9
