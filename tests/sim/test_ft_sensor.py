"""sim.ft_sensor: the Mini45 model's range, saturation flag, noise and bias."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from sim.ft_sensor import FtSensor, FtSensorConfig

RANGE = np.array([290.0, 290.0, 580.0, 10.0, 10.0, 10.0])  # Mini45 SI-290-10


def test_off_is_exact() -> None:
    s = FtSensor(FtSensorConfig(enabled=False), np.random.default_rng(0))
    w = np.array([1000.0, -3.0, 2.0, 0.1, 20.0, -0.3])
    r = s.read(w)
    assert np.array_equal(r.wrench, w) and not r.saturated


@pytest.mark.parametrize("axis", range(6))
def test_each_axis_saturates_at_its_range(axis: int) -> None:
    s = FtSensor(FtSensorConfig(), np.random.default_rng(1))
    w = np.zeros(6)
    w[axis] = 0.9 * RANGE[axis]
    assert not s.read(w).saturated
    w[axis] = -1.5 * RANGE[axis]
    r = s.read(w)
    assert r.saturated
    assert r.wrench[axis] == -RANGE[axis]


def test_noise_and_bias_statistics() -> None:
    cfg = FtSensorConfig()
    sensors = [FtSensor(cfg, np.random.default_rng(k)) for k in range(200)]
    biases = np.array([s.bias for s in sensors])
    assert biases[:, :3].std() == pytest.approx(0.1, rel=0.15)
    assert biases[:, 3:].std() == pytest.approx(0.002, rel=0.15)
    s = sensors[0]
    samples = np.array([s.read(np.zeros(6)).wrench for _ in range(4000)])
    assert samples.mean(axis=0) == pytest.approx(s.bias, abs=0.01)
    assert samples[:, :3].std(axis=0) == pytest.approx([0.125] * 3, rel=0.08)
    assert samples[:, 3:].std(axis=0) == pytest.approx([1 / 376] * 3, rel=0.08)


def test_exact_bias_and_frozen_config() -> None:
    cfg = FtSensorConfig(bias=(1.0, 0.0, -2.0, 0.0, 0.0, 0.01), noise_std=(0.0,) * 6)
    r = FtSensor(cfg, np.random.default_rng(0)).read(np.zeros(6))
    assert r.wrench == pytest.approx([1.0, 0.0, -2.0, 0.0, 0.0, 0.01])
    with pytest.raises(ValidationError):
        cfg.enabled = False  # type: ignore[misc]
