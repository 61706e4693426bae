"""``python -m sim.kernels.warm``: compile (and cache) the kernels ahead of the first tick.

Runs the cell through the paths whose kernels compile on first use: a tick at rest, a plan to a
screw, the bit on the screw with the drill on and K_f compliant (contacts, constraint rows,
the tool term). Run by ``make install`` (once per checkout, again when a kernel's source
changes) and by the image build (the Dockerfile), so that the live server's first ticks, its
first screw and each test worker do not wait for numba (a kernel that is not cached compiles
on first use, inside a tick). The insert run is enough: the two-screw and abuse scenarios call
no kernel with types it did not (``tests/sim/test_kernels.py``).
Prints the sim time run and how long it took [s].
"""

from __future__ import annotations

import time

from sim.scenarios import insert


def main() -> int:
    t0 = time.perf_counter()
    out = insert.run({}, seed=0)  # vision off there: the kernels are all in the tick
    print(f"kernels compiled and cached: {out.get('sim_time_s', 0.0):.1f} s of sim time"
          f" in {time.perf_counter() - t0:.1f} s")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
