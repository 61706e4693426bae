"""``make bench``: performance figures as one JSON object (also written to ``--out``).

Headless: the full loop of the twin (physics + estimator + contact-adaptive controller + planner
+ FSM, vision off) at 1 kHz, against bare ``mj_step`` of the same model in the same run, one core
(CPU time, alternating windows of each, the least of each: :func:`headless`).
``tick_stages_us``: µs per tick by named stage; ``tick_us_by_holes`` (and
``bare_step_us_by_holes``): a cell with 1, 6 and 24 holes, an idle screw in each;
``rtf_two_screws_vision`` and ``detection_ms`` (p50, max): ``cotwin run two-screws`` with vision
on (bench/stages.py says how each is measured).
Live (when ``bench/live.py`` is present and ``--no-live`` is not given): a real server with
WebSocket and viser clients on loopback, and GO's latency during a burst of steps
(``bench/bounds.py``), tick overruns and RTF while screws are detected, on the vision worker and
inline (``bench/detection_live.py``), 1/10/50 WebSocket clients (``bench/ws_scaling.py``).
Load (``bench/load.py``, unless ``--no-load``): a two-screw run driven while 50 WebSocket clients
watch (10 never read), then the server's memory over 100 resets. GUI (``bench/gui.py``, unless
``--no-gui``): ``gui_click_to_visible_ms`` in Chromium with the 3D view shown, and
``viewer_frames_per_s`` of the 3D view with and without shadows (``bench/viewer_frames.py``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import mujoco

from bench.stages import (
    detection_figures,
    stage_profile,
    tick_us_by_holes,
    twin_build_ms,
    two_screw_stages_us,
)
from sim.config import apply_overrides, load_config
from sim.twin import Twin


def headless(ticks: int = 5000, rounds: int = 10) -> dict[str, float]:
    """The full loop against bare ``mj_step`` of the same model, in alternating windows of
    ``ticks // rounds`` each (CPU time; each figure the least of its windows): a change of the
    machine's load between the two measurements would otherwise skew their ratio. The bare
    steps run on a copy of the twin's state, taken before each window (the twin's own data is
    not stepped without its controller)."""
    cfg = apply_overrides(load_config(), {"vision.enabled": False})
    tw = Twin(cfg)
    tw.advance(200)  # warm-up
    m, d = tw.world.model, tw.world.data
    bare_d = mujoco.MjData(m)
    n = max(1, ticks // rounds)
    full = bare = float("inf")
    for _ in range(rounds):
        t0 = time.process_time()
        tw.advance(n)
        full = min(full, (time.process_time() - t0) / n)
        mujoco.mj_copyData(bare_d, m, d)
        t0 = time.process_time()
        for _ in range(n):
            mujoco.mj_step(m, bare_d)
        bare = min(bare, (time.process_time() - t0) / n)
    dt = tw.dt
    return {
        "rtf_headless": dt / full,
        "rtf_bare_mj_step": dt / bare,
        "ratio_headless_to_bare": bare / full,
        "us_per_tick": full * 1e6,
        "us_per_bare_step": bare * 1e6,
        "ticks": float(n * rounds),
    }


#: the stages of a tick (sim.twin.Twin._tick_once), by the function that does each
STAGES = {
    "world_measure": ("sim/world.py", "tick_state"),
    "controller": ("sim/control/controller.py", "update"),
    "reflexes": ("sim/safety.py", "guard"),
    "operator_vision_fsm": ("sim/twin_core.py", "_sense_and_decide"),
    "world_step": ("sim/world.py", "step"),
}


def tick_profile(ticks: int = 3000) -> dict[str, float]:
    """Share of each stage in the profiled tick (cProfile cumulative time; the profiler slows
    every call, so the shares, not the absolute times, are the figure)."""
    import cProfile
    import pstats

    cfg = apply_overrides(load_config(), {"vision.enabled": False})
    tw = Twin(cfg)
    tw.world.place_screw(1)  # a screw in the cell: its contacts and constraint rows count
    tw.advance(200)
    prof = cProfile.Profile()
    prof.enable()
    tw.advance(ticks)
    prof.disable()
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    total = sum(v[3] for k, v in stats.items() if k[2] == "_tick_once")
    out: dict[str, float] = {}
    for name, (path, func) in STAGES.items():
        cum = sum(v[3] for k, v in stats.items() if k[0].endswith(path) and k[2] == func)
        out[f"{name}_share"] = cum / total if total else 0.0
    out["rest_share"] = max(0.0, 1.0 - sum(out.values()))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench")
    p.add_argument("--out", default="bench.json")
    p.add_argument("--ticks", type=int, default=5000)
    p.add_argument("--no-live", action="store_true")
    p.add_argument("--no-vision", action="store_true", help="skip the two-screw vision run")
    p.add_argument("--no-runs", action="store_true", help="skip the scripted-run figures")
    p.add_argument("--no-load", action="store_true", help="skip bench/load.py (50 clients, resets)")
    p.add_argument("--no-gui", action="store_true", help="skip bench/gui.py (Chromium clicks)")
    args = p.parse_args(argv)
    result: dict[str, object] = {"headless": headless(args.ticks)}
    result.update(result["headless"])  # type: ignore[arg-type]
    result["tick_profile"] = tick_profile()
    result["tick_stages_us"] = stage_profile()
    result.update(tick_us_by_holes())
    result["twin_build_ms"] = twin_build_ms()
    if not args.no_vision:
        result.update(detection_figures())
        result["two_screw_stages_us"] = two_screw_stages_us()
    if not args.no_runs:
        from bench.runs import run_runs_bench

        result.update(run_runs_bench())
    if not args.no_live:
        try:
            from bench.live import run_live_bench
        except ImportError:
            print("bench: bench/live.py not available, live figures skipped", file=sys.stderr)
        else:
            result.update(run_live_bench())
        from bench.bounds import run_bounds_bench
        from bench.detection_live import run_detection_live_bench
        from bench.ws_scaling import run_ws_scaling_bench

        result.update(run_bounds_bench(repeats=10))
        result.update(run_detection_live_bench())
        result.update(run_ws_scaling_bench())
    if not args.no_live and not args.no_gui:
        from bench.gui import run_gui_bench
        from bench.viewer_frames import run_viewer_frames_bench

        result.update(run_gui_bench())
        result.update(run_viewer_frames_bench())
    if not args.no_live and not args.no_load:
        from bench.load import run_load_bench

        result.update(run_load_bench())
    text = json.dumps(result, indent=2, default=float)
    with open(args.out, "w") as f:
        f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
