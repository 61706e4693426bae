"""``cotwin``: the command line.

    cotwin run SCENARIO [--json] [--seed N] [--controller adaptive|impedance] [--set KEY=VALUE ...]
    cotwin compare [--json] [--plot FILE.png] [--kf 0.001,0.003,...]
    cotwin sweep SCENARIO [--seeds 20] [--workers N] [--json] [--set KEY=VALUE ...]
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
    fn = scenarios.load(args.scenario)
    result = fn(overrides=overrides, seed=args.seed)
    _print(result, args.json)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from sim.scenarios.compare import run_compare

    kfs = [float(x) for x in args.kf.split(",")] if args.kf else None
    result = run_compare(kf_values=kfs, overrides=_parse_sets(args.set), plot=args.plot)
    _print(result, args.json)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from sim.scenarios.sweep import sweep

    result = sweep(args.scenario, args.seeds, _parse_sets(args.set), args.workers)
    _print(result, args.json)
    return 0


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
    r.set_defaults(func=_cmd_run)

    c = sub.add_parser("compare", help="Fig. 6: impedance vs contact-adaptive for several K_f z")
    c.add_argument("--json", action="store_true")
    c.add_argument("--plot", metavar="FILE.png", default=None, help="write the force curves")
    c.add_argument("--kf", default=None, help="comma-separated K_f z values [m/N]")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    c.set_defaults(func=_cmd_compare)

    w = sub.add_parser("sweep", help="run a scenario over seeds 0..N-1 in worker processes")
    w.add_argument("scenario", choices=sorted(REGISTRY))
    w.add_argument("--seeds", type=int, default=20)
    w.add_argument("--workers", type=int, default=None, help="default: one per core")
    w.add_argument("--json", action="store_true")
    w.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    w.set_defaults(func=_cmd_sweep)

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
