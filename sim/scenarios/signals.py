"""Signal processing the scenarios share: the F/T force as a plot or a summary shows it."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

#: the F/T signal low-passed as the Mini45's acquisition filter would (first order) [Hz]
FT_FILTER_HZ = 50.0
#: how the summaries name it (the filter of every ``peak_force_z_n``)
FT_FILTER_NAME = "first-order low-pass 50 Hz, causal, on the 1 kHz signal"


def lowpass_alpha(dt: float, hz: float) -> float:
    """Gain of the discrete first-order low-pass y += α (x − y) at sample period dt [s]."""
    return dt / (dt + 1.0 / (2.0 * math.pi * hz))


def lowpass(x: NDArray[np.float64], dt: float, hz: float, y0: float = 0.0) -> NDArray[np.float64]:
    """First-order low-pass of the samples ``x`` (period dt), starting from ``y0``."""
    a = lowpass_alpha(dt, hz)
    out = np.empty_like(x, dtype=np.float64)
    y = y0
    for k, v in enumerate(x):
        y += a * (float(v) - y)
        out[k] = y
    return out
