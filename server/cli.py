"""``cotwin``: the command line.

    cotwin run SCENARIO [--json] [--seed N] [--controller adaptive|impedance] [--set KEY=VALUE ...]
    cotwin compare [--json] [--plot FILE.png] [--kf 0.001,0.003,...]
    cotwin sweep SCENARIO [--seeds 20] [--grid KEY=V1,V2 ...] [--controller C] [--workers N]
                 [--executor local|ray] [--address HOST:PORT] [--json] [--set KEY=VALUE ...]
    cotwin runs submit|list|show|cancel|export ...   (see server/cli_runs.py)
    cotwin serve [--host 127.0.0.1] [--port 8000] [--viser-port 8080] [--speed 1.0]

``run`` and ``compare`` are headless (no server, no web imports): one JSON object on stdout with
``--json``, logs on stderr. Bad input gives a one-line message and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

from pydantic import ValidationError

log = logging.getLogger("cotwin")

SET_HELP = (
    "override a config value (repeatable), dotted keys into the cell config, e.g. "
    "--set kf_z=0.001 --set table.tilt_deg=10 --set vision.noise_scale=2 "
    "--set drill.clutch_torque_nm=1.5 --set damage_limit_n=100; "
    "`cotwin run SCENARIO --list-keys` prints every key"
)


def _parse_sets(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        out[key.strip()] = value.strip()
    return out


def _print(result: dict[str, Any], as_json: bool) -> None:
    if as_json:
        sys.stdout.write(json.dumps(result, default=float) + "\n")
        return
    for key, value in result.items():
        if isinstance(value, list | dict):
            value = json.dumps(value, default=float)
        elif isinstance(value, float):
            value = f"{value:.6g}"
        print(f"{key:28s} {value}")


def _cmd_run(args: argparse.Namespace) -> int:
    from sim import scenarios

    if args.list_keys:
        from sim.config import override_keys

        own = scenarios.list_keys(args.scenario)  # a scenario with keys of its own lists them
        print("\n".join(own if own is not None else override_keys()))
        return 0
    overrides = _parse_sets(args.set)
    if args.controller is not None:
        overrides["controller"] = args.controller
    if not args.record:
        result = scenarios.load(args.scenario)(overrides=overrides, seed=args.seed)
        _print(result, args.json)
        return 0
    from sim.runs.execute import execute
    from sim.runs.export import FORMATS, write
    from sim.runs.spec import RunSpec

    for path in args.record:
        if not path.endswith(FORMATS):
            raise ValueError(f"--record: the file must end in one of {', '.join(FORMATS)}: {path}")
    controller = overrides.pop("controller", None)
    spec = RunSpec.model_validate(
        {
            "scenario": args.scenario,
            "controller": controller,
            "overrides": overrides,
            "seed": args.seed,
        }
    ).check()
    res = execute(spec, record_hz=args.record_hz)
    if res.status != "done" or res.summary is None:
        raise ValueError(f"the run failed: {res.error}")
    if res.telemetry is None:
        raise ValueError(f"{args.scenario} drives no twin: nothing to record")
    for path in args.record:
        write(path, res.telemetry, title=f"{args.scenario} seed {args.seed}")
    _print(res.summary, args.json)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from sim.scenarios.compare import run_compare

    kfs = [float(x) for x in args.kf.split(",")] if args.kf else None
    result = run_compare(kf_values=kfs, overrides=_parse_sets(args.set), plot=args.plot)
    _print(result, args.json)
    return 0


def _parse_grid(items: list[str]) -> dict[str, list[Any]]:
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not key.strip() or not values.strip():
            raise ValueError(f"--grid expects KEY=V1,V2,..., got {item!r}")
        grid[key.strip()] = [_scalar(v.strip()) for v in values.split(",") if v.strip()]
    return grid


def _scalar(text: str) -> Any:
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return text
    return value if isinstance(value, bool | int | float | str) else text


def _progress(enabled: bool) -> Any:
    """A tqdm bar on stderr (``--json`` output on stdout stays clean)."""
    if not enabled:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=0, unit="run", file=sys.stderr, desc="sweep")

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    return bar, update


def _cmd_sweep(args: argparse.Namespace) -> int:
    from sim.scenarios.sweep import sweep

    overrides = _parse_sets(args.set)
    bar, update = _progress(not args.no_progress)
    try:
        if not args.grid:
            if args.controller is not None:
                overrides["controller"] = args.controller
            seeds = 20 if args.seeds is None else args.seeds
            result = sweep(
                args.scenario, seeds, overrides, args.workers, args.executor, args.address, update
            )
        else:
            result = _grid_sweep(args, overrides, update)
    finally:
        if bar is not None:
            bar.close()
    _print(result, args.json)
    return 0


def _grid_sweep(args: argparse.Namespace, overrides: dict[str, str], update: Any) -> Any:
    from sim.runs.executor import make_executor
    from sim.runs.spec import SweepSpec
    from sim.runs.sweep import run_sweep

    grid = _parse_grid(args.grid)
    if args.seeds is not None:
        if args.seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
        grid.setdefault("seed", list(range(args.seeds)))
    spec = SweepSpec.model_validate(
        {
            "scenario": args.scenario,
            "controller": args.controller,
            "overrides": overrides,
            "grid": grid,
        }
    )
    spec.expand()  # a bad key fails here, before any worker starts
    ex = make_executor(args.executor, args.address, args.workers)
    try:
        out = run_sweep(spec, ex, update)
    finally:
        ex.shutdown()
    for r in out["runs"]:
        if r["summary"] is not None:
            r["summary"].pop("events", None)
            r["summary"].pop("curve", None)
    return out


def _cmd_serve(args: argparse.Namespace) -> int:
    from server.app import serve

    serve(host=args.host, port=args.port, viser_port=args.viser_port, speed=args.speed)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from sim.scenarios import REGISTRY

    p = argparse.ArgumentParser(prog="cotwin", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser(
        "run",
        help="run a headless scenario",
        description="scenarios: " + ", ".join(sorted(REGISTRY)),
    )
    r.add_argument("scenario", choices=sorted(REGISTRY))
    r.add_argument("--json", action="store_true", help="one JSON object on stdout")
    r.add_argument("--seed", type=int, default=0, help="random seed (vision noise, operator)")
    r.add_argument("--controller", choices=["adaptive", "impedance"], default=None)
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    r.add_argument("--list-keys", action="store_true", help="list the keys --set accepts")
    r.add_argument(
        "--record",
        action="append",
        default=[],
        metavar="FILE",
        help="record the run's telemetry to FILE (.npz, .csv, .mcap or .png; repeatable)",
    )
    r.add_argument("--record-hz", type=float, default=100.0, help="record rate (default 100 Hz)")
    r.set_defaults(func=_cmd_run)

    c = sub.add_parser("compare", help="Fig. 6: impedance vs contact-adaptive for several K_f z")
    c.add_argument("--json", action="store_true")
    c.add_argument("--plot", metavar="FILE.png", default=None, help="write the force curves")
    c.add_argument("--kf", default=None, help="comma-separated K_f z values [m/N]")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    c.set_defaults(func=_cmd_compare)

    w = sub.add_parser(
        "sweep", help="run a scenario over seeds and a grid of overrides, in worker processes"
    )
    w.add_argument("scenario", choices=sorted(REGISTRY))
    w.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default 20, no grid)")
    w.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a grid axis (repeatable): an override key, `seed` or `controller`",
    )
    w.add_argument("--controller", choices=["adaptive", "impedance"], default=None)
    w.add_argument("--workers", type=int, default=None, help="default: one per core")
    w.add_argument("--executor", choices=["local", "ray"], default="local")
    w.add_argument(
        "--address", default=None, help="Ray cluster address (default $COTWIN_RAY_ADDRESS)"
    )
    w.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    w.add_argument("--json", action="store_true")
    w.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    w.set_defaults(func=_cmd_sweep)

    from server.cli_runs import add_parser as add_runs

    add_runs(sub, SET_HELP)

    s = sub.add_parser("serve", help="the live twin: GUI, REST, WebSocket, 3D view")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--viser-port", type=int, default=8080)
    s.add_argument("--speed", type=float, default=1.0, help="real-time factor target")
    s.set_defaults(func=_cmd_serve)
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(message)s")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ValidationError as exc:
        errs = "; ".join(f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors())
        print(f"cotwin: invalid configuration: {errs}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as exc:
        msg = exc.args[0] if exc.args else str(exc)
        print(f"cotwin: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `cotwin run ... | head`
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
