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


def test_every_stage_of_the_two_screw_profile_is_timed() -> None:
    """The two-screw profile's timers find their functions (a short stretch with vision on, a
    screw placed and detected, GO: the robot moving, the operator and vision polled)."""
    from bench.stages import TWO_SCREW_STAGES, two_screw_stages_us
    from sim.config import load_config
    from sim.twin import Twin

    def stretch() -> dict[str, float]:
        tw = Twin(load_config())
        tw.world.place_screw(1)
        tw.advance(200)
        tw.register_detection(1, tw.world.screw_frame(1), {"hole": 1})
        tw.press("GO")
        tw.advance(300)
        return {"sim_time_s": tw.world.t}

    out = two_screw_stages_us(stretch)
    assert out["ticks"] == 500.0 and out["sim_time_s"] > 0.49
    assert all(out[f"{s}_us"] > 0.0 for s in TWO_SCREW_STAGES), out
    assert sum(out[f"{s}_us"] for s in TWO_SCREW_STAGES) < out["wrapped_us_per_tick"]
    from sim.world import World

    assert not hasattr(World.step, "__wrapped__") and World.step.__name__ == "step"  # restored
