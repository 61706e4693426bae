"""``cotwin compare``: the paper's Fig. 6, impedance vs contact-adaptive for several K_f z.

Runs ``insert`` once with the impedance controller (the paper's "stiff K_f") and once per K_f z
value with the contact-adaptive controller, in worker processes (one per core), and returns a
table of the ``insert`` summaries (per run ``peak_force_z_raw_n``, the 1 kHz peak, and
``peak_force_z_n``, the same signal through the filter named in ``ft_filter``); ``plot`` writes
the axial force curves (F_ext^T along the screw axis: the filtered 1 kHz signal the summary's
peak comes from, every 10th sample, with the raw signal faint behind it) and the E term.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from sim.scenarios.insert import run as run_insert
from sim.scenarios.signals import FT_FILTER_HZ

DEFAULT_KF = (0.001, 0.002, 0.003, 0.005)


def _one(args: tuple[str, float | None, dict[str, str]]) -> dict[str, Any]:
    controller, kf, overrides = args
    ov = dict(overrides)
    ov["controller"] = controller
    if kf is not None:
        ov["kf_z"] = str(kf)
    return run_insert(ov)


def run_compare(
    kf_values: list[float] | None = None,
    overrides: dict[str, str] | None = None,
    plot: str | None = None,
    workers: int | None = None,
) -> dict[str, Any]:
    wall0 = time.perf_counter()
    kfs = list(kf_values) if kf_values else list(DEFAULT_KF)
    for k in kfs:
        if not k > 0:
            raise ValueError(f"K_f z values must be > 0 m/N, got {k}")
    ov = dict(overrides or {})
    jobs: list[tuple[str, float | None, dict[str, str]]] = [("impedance", None, ov)]
    jobs += [("adaptive", k, ov) for k in kfs]
    n = workers or min(len(jobs), os.cpu_count() or 1)
    if n > 1:
        with ProcessPoolExecutor(max_workers=n) as pool:
            runs = list(pool.map(_one, jobs))
    else:
        runs = [_one(j) for j in jobs]
    if plot:
        _plot(runs, plot)
    imp = runs[0]["peak_force_z_n"]
    paper = next((r for r in runs[1:] if abs(r["kf_z"] - 0.003) < 1e-12), None)
    result: dict[str, Any] = {
        "runs": [{k: v for k, v in r.items() if k != "curve"} for r in runs],
        "ft_filter": runs[0]["ft_filter"],
        "impedance_peak_n": imp,
        "impedance_peak_raw_n": runs[0]["peak_force_z_raw_n"],
        "adaptive_peak_n_at_paper_kf": paper["peak_force_z_n"] if paper else None,
        "adaptive_peak_raw_n_at_paper_kf": paper["peak_force_z_raw_n"] if paper else None,
        "ratio_adaptive_to_impedance": (paper["peak_force_z_n"] / imp) if paper and imp else None,
        "plot": plot,
        "wall_time_s": time.perf_counter() - wall0,
    }
    return result


def _plot(runs: list[dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax_f, ax_e) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for r in runs:
        c = np.array(r["curve"])
        if c.size == 0:
            continue
        label = "impedance" if r["controller"] == "impedance" else f"adaptive K_f z={r['kf_z']}"
        # columns: t, raw, filtered (the summary's filter on the 1 kHz signal), E
        (line,) = ax_f.plot(c[:, 0], c[:, 2], label=label, lw=1.2)
        ax_f.plot(c[:, 0], c[:, 1], lw=0.5, alpha=0.3, color=line.get_color())
        ax_e.plot(c[:, 0], c[:, 3] * 1e3, lw=1.2)
    ax_f.set_ylabel(f"F_ext^T along screw axis [N]\n({FT_FILTER_HZ:g} Hz low-pass; raw faint)")
    ax_f.legend(fontsize=8)
    ax_f.grid(alpha=0.3)
    ax_e.set_ylabel("E along axis [mm]")
    ax_e.set_xlabel("time since stroke start [s]")
    ax_e.grid(alpha=0.3)
    fig.suptitle("S2 insert_screw: impedance vs contact-adaptive (cf. paper Fig. 6)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
