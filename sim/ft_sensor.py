"""The ATI Mini45 F/T sensor at the flange, as the controller would read it at 1 kHz.

Input: the true wrench the tool exerts on the sensor, in X_T (the sensor's tool-side frame,
z along the bit), about the X_T origin: [Fx, Fy, Fz] in N, [Tx, Ty, Tz] in N·m. Output: the
reading = clip(true + bias + noise, ±range), per axis, once per 1 ms sample.

Figures (calibration SI-290-10 of the Mini45, ATI Industrial Automation, "Mini45 F/T sensor"
specifications, metric calibrations table):

- calibrated sensing range ±290 N (Fx, Fy), ±580 N (Fz), ±10 N·m (Tx, Ty, Tz); beyond it the
  reading saturates (here: held at the range, and :attr:`FtReading.saturated` set, as the
  sensor's out-of-range status bit would be);
- resolution 1/8 N (Fx, Fy, Fz) and 1/376 N·m (Tx, Ty, Tz). ATI states resolution as the
  noise-limited step the system resolves; it is read here as the standard deviation of white
  noise at the 1 kHz sample rate (one reading; the actual noise depends on the DAQ and filter);
- bias: the sensor is tared before use, so the bias is what is left of the zero offset after the
  tare (thermal drift over a session, mounting): *an assumption*, not a datasheet figure, of
  0.1 N and 0.002 N·m standard deviation per axis (a little under one resolution step), drawn
  once per sensor from the seed (or given exactly). An untared sensor is off by far more.

Off (``enabled=False``) it returns the true wrench unchanged: unit tests that need exact values
turn it off; the cell has it on by default (sim.world.WorldConfig).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from sim.kernels.cell import ft_sample

Vec6 = tuple[float, float, float, float, float, float]


class FtSensorConfig(BaseModel):
    """Range, noise and bias of the F/T sensor, per axis [Fx, Fy, Fz (N), Tx, Ty, Tz (N·m)]."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    range: Vec6 = Field(
        (290.0, 290.0, 580.0, 10.0, 10.0, 10.0), description="calibrated range, SI-290-10"
    )
    noise_std: Vec6 = Field(
        (0.125, 0.125, 0.125, 1.0 / 376.0, 1.0 / 376.0, 1.0 / 376.0),
        description="white noise std per 1 kHz sample = the datasheet resolution",
    )
    bias_std: Vec6 = Field(
        (0.1, 0.1, 0.1, 0.002, 0.002, 0.002),
        description="residual zero offset after the tare, std (assumption)",
    )
    bias: Vec6 | None = Field(None, description="exact bias; None: drawn from bias_std")


@dataclass(frozen=True, slots=True)
class FtReading:
    wrench: NDArray[np.float64]  # (6,) [N, N·m] in X_T
    saturated: bool  # any axis at its range


class FtSensor:
    """One sensor: its bias is fixed at construction (per seed), its noise drawn per sample."""

    def __init__(self, config: FtSensorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.range = np.asarray(config.range, dtype=float)
        self.noise_std = np.asarray(config.noise_std, dtype=float)
        if config.bias is not None:
            self.bias = np.asarray(config.bias, dtype=float)
        else:
            self.bias = rng.normal(0.0, 1.0, 6) * np.asarray(config.bias_std, dtype=float)
        self._block = np.zeros((0, 6))
        self._k = self.BLOCK

    BLOCK = 1024  # noise samples drawn at once (one draw per second of readings, not per tick)

    def next_noise(self) -> NDArray[np.float64]:
        """The next sample's noise (6,) (a row of the block drawn once per BLOCK samples)."""
        if self._k >= self.BLOCK:
            self._block = self.rng.standard_normal((self.BLOCK, 6)) * self.noise_std
            self._k = 0
        row: NDArray[np.float64] = self._block[self._k]
        self._k += 1
        return row

    def read(self, true_wrench: NDArray[np.float64]) -> FtReading:
        """The reading for the true wrench (6,) the tool exerts on the sensor, in X_T."""
        w = np.asarray(true_wrench, dtype=float)
        if not self.config.enabled:
            return FtReading(w.copy(), False)
        y = np.empty(6)
        # + bias + noise, clipped to the range
        saturated = ft_sample(w, self.bias, self.next_noise(), self.range, y)
        return FtReading(y, bool(saturated))
