"""The range of gains in which the 1 kHz loop stays stable, and the check every gain change passes.

:func:`check_gains` raises :class:`GainRangeError` (a ``sim.errors.CommandError`` naming the dotted
config key and the allowed range) for a value outside :data:`RANGES` or a combination outside the
tool-loop bounds below. The twin runs it on construction and on every live change, the CLI on
``--set``.

Where the bounds come from (T = 1 ms, semi-implicit Euler as MuJoCo integrates):

* A sampled, critically damped mass-spring loop m ẍ = −K x − D ẋ has the characteristic
  polynomial z² − (2 − a − b) z + (1 − b), a = (ωT)², b = 2ζωT, ω = √(K/m). Jury's test gives
  stability for ωT < 2√2 − 2 ≈ 0.83 (ζ = 1). cotwin allows ωT ≤ 0.2, a margin of 4 for what
  the linear model leaves out (Λ cached for 20 ms, the observer and F/T filters, contacts):
  K ≤ m_min (0.2 / T)².
* m_min from the model (:data:`LAMBDA_MIN`): the smallest effective mass at X_C over 400
  sampled postures around Q_HOME (±0.6 rad per joint), 1/λ_max of the translational and
  rotational blocks of J_C M⁻¹ J_Cᵀ: 0.61 kg and 8.2e-3 kg·m²; the smallest joint inertia
  (joint 7, link side) 9.2e-3 kg·m². Hence K_trans ≤ 24 000 N/m, K_rot ≤ 328 N·m/rad (allowed
  300), K_ns ≤ 368 N·m/rad (allowed 300); D_ns ≤ 5 N·m·s/rad keeps the damping step
  D·T/I ≤ 0.55 < 1. ``tests/sim/test_gains.py`` recomputes the masses from the model.
* K_trans is bounded lower by the hand-guiding loop (Eq. (7) through the momentum observer),
  which this linear bound leaves out. Measured with the abuse scenario's coupling (the
  operator pushing the bit into a screw, K_rot 100-300): peak joint speed 0.63 rad/s at
  K_trans = 1000, 0.71 at 5000, 1.07 at 10 000, and a joint-speed reflex (unstable) at 20 000.
  cotwin allows K_trans ≤ 5000 N/m.
* Momentum observer (forward Euler): pole 1 − K_O T; K_O ≤ 0.5 / T = 500 rad/s keeps it
  monotone with a margin of 2.
* Eq. (7): the human's hand is a spring k_h ≲ 1000 N/m (arm endpoint stiffness) in series
  with x_d: the per-tick integral has loop gain k_h / K_f1 (< 2 for stability) and the
  proportional term k_h / K_f2 (< 1): K_f1_trans ≥ 1000, K_f2_trans ≥ 2000 (×2 margin);
  rotational, k_h ≲ 10 N·m/rad: K_f1_rot ≥ 10, K_f2_rot ≥ 20.
* Eq. (8), the tool loop through the stiff bit-screw contact. Not derived from a linear model:
  the loop is unilateral (the bit lifts off) and a linear analysis predicts stability far past
  where the simulation chatters. Measured instead (``cotwin compare``, PAPER_NOTES and
  controller.py): with the 5 Hz F/T low-pass, K_d·K_f4 = 5 is stable, at 10 Hz 3 is; cotwin
  allows K_d·K_f4 ≤ 25 Hz / tool_filter_hz (5 at 5 Hz, 2.5 at 10 Hz) on each compliant axis, and
  the integral K_d·K_f3 ≤ 2π·tool_filter_hz [1/s] (its crossover below the filter's bandwidth).
* Torque limits at or below the Panda's (87/12 N·m, 1000 N·m/s).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import Any

from sim.control.controller import ControllerConfig
from sim.control.impedance import PANDA_DTAU_MAX, PANDA_TAU_MAX
from sim.errors import CommandError

#: smallest effective masses from the model (see the module docstring) [kg, kg·m², kg·m²]
LAMBDA_MIN = {"trans": 0.61, "rot": 8.2e-3, "joint": 9.2e-3}

#: dotted key -> (min, max, unit): inclusive bounds (min None: only > 0)
RANGES: dict[str, tuple[float | None, float, str]] = {
    "controller.impedance.K_trans": (None, 5000.0, "N/m"),
    "controller.impedance.K_rot": (None, 300.0, "N·m/rad"),
    "controller.impedance.damping_ratio": (0.3, 2.0, "-"),
    "controller.impedance.K_ns": (0.0, 300.0, "N·m/rad"),
    "controller.impedance.D_ns": (0.0, 5.0, "N·m·s/rad"),
    "controller.impedance.dtau_max": (None, PANDA_DTAU_MAX, "N·m/s"),
    "controller.impedance.lambda_reg": (1e-6, 0.1, "1/kg"),
    "controller.observer_gain": (1.0, 500.0, "rad/s"),
    "controller.adaptive.K_f1_trans": (1000.0, 1e9, "N/m per tick"),
    "controller.adaptive.K_f1_rot": (10.0, 1e9, "N·m/rad per tick"),
    "controller.adaptive.K_f2_trans": (2000.0, 1e9, "N/m"),
    "controller.adaptive.K_f2_rot": (20.0, 1e9, "N·m/rad"),
    "controller.adaptive.kf3_scale": (0.0, 100.0, "-"),
    "controller.adaptive.kf4_scale": (0.0, 10.0, "-"),
}


class GainRangeError(CommandError):
    """A gain outside its stable range: ``field`` the dotted key, ``allowed`` the range text."""

    def __init__(self, field: str, value: Any, allowed: str) -> None:
        super().__init__(f"{field} = {value} is outside the stable range: {allowed}", field)
        self.allowed = allowed


def range_text(key: str) -> str | None:
    """The stable range of a dotted gain key in words ("> 0 and ≤ 5000 N/m"); None if the key
    has no range here."""
    if key not in RANGES:
        return None
    lo, hi, unit = RANGES[key]
    low = "> 0" if lo is None else f"≥ {lo:g}"
    return f"{low} and ≤ {hi:g} {unit}"


def _get(data: dict[str, Any], key: str) -> Any:
    node: Any = data
    for part in key.split(".")[1:]:
        node = node[part]
    return node


def check_gains(
    controller: ControllerConfig, kf_S: tuple[float, ...], changed: Collection[str] = ()
) -> None:
    """Raise :class:`GainRangeError` unless every gain is finite and inside its stable range.

    ``kf_S``: the diagonal K_f in X_S that the planner applies in S2 (m/N ×3, rad/(N·m) ×3).
    ``changed``: the dotted keys just changed; a combined bound names one of them.
    """
    data = {"controller": controller.model_dump()}
    for key, (lo, hi, _) in RANGES.items():
        v = float(_get(data, "x." + key))
        ok = math.isfinite(v) and (v > 0 if lo is None else v >= lo) and v <= hi
        if not ok:
            raise GainRangeError(key, v, range_text(key) or "")
    imp = controller.impedance
    for j, (v, top) in enumerate(zip(imp.tau_max, PANDA_TAU_MAX, strict=True)):
        if not (math.isfinite(v) and 0 < v <= top):
            raise GainRangeError(
                f"controller.impedance.tau_max.{j}", v, f"> 0 and ≤ {top:g} N·m (the Panda's)"
            )
    for j, v in enumerate(kf_S):
        if not math.isfinite(v):
            raise GainRangeError(f"planner.kf_S.{j}", v, "finite, ≥ 0")
    f_hz = controller.tool_filter_hz
    ad = controller.adaptive
    p_max = 25.0 / f_hz  # K_d·K_f4 on one axis
    i_max = 2.0 * math.pi * f_hz  # K_d·K_f3 [1/s]
    for j, kf in enumerate(kf_S):
        K = imp.K_trans if j < 3 else imp.K_rot
        k_key = f"controller.impedance.{'K_trans' if j < 3 else 'K_rot'}"
        if K * kf * ad.kf4_scale > p_max:
            top = p_max / (K * ad.kf4_scale)
            values = {k_key: K, "controller.adaptive.kf4_scale": ad.kf4_scale}
            name = next((n for n in values if n in changed), f"planner.kf_S.{j}")
            raise GainRangeError(
                name,
                values.get(name, kf),
                f"K_d·K_f4 ≤ {p_max:.2f} with the {f_hz:g} Hz F/T filter: K_f ≤ {top:.3g} at "
                f"K_d = {K:g} and kf4_scale = {ad.kf4_scale:g}",
            )
        if K * kf * ad.kf3_scale > i_max:
            top = i_max / (K * kf) if kf > 0 else math.inf
            raise GainRangeError(
                "controller.adaptive.kf3_scale",
                ad.kf3_scale,
                f"K_d·K_f3 ≤ {i_max:.1f} 1/s: kf3_scale ≤ {top:.3g} at K_d = {K:g}, K_f = {kf:g}",
            )
