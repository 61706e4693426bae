"""sim.world: plates with another number of holes, idle screws, the torque-sensor noise stream."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from sim.ft_sensor import FtSensorConfig
from sim.world import N_ARM, World, WorldConfig


def test_a_hole_grid_replaces_the_models_holes() -> None:
    w = World(WorldConfig(hole_grid=(4, 6)))
    assert w.n_holes == 24 and len(w.drive.screws) == 24
    p = np.array([w.hole_frame(i).p for i in range(24)])
    plate = w.model.body("plate").id
    centre = w.data.xpos[plate]
    # on the plate's top (z = its origin), inside its 0.18 x 0.28 m, on a 4 x 6 grid
    assert np.allclose(p[:, 2], centre[2])
    assert np.all(np.abs(p[:, 0] - centre[0]) <= 0.09) and np.all(
        np.abs(p[:, 1] - centre[1]) <= 0.14
    )
    assert len(np.unique(np.round(p[:, 0], 6))) == 4 and len(np.unique(np.round(p[:, 1], 6))) == 6
    one = World(WorldConfig(hole_grid=(1, 1)))
    assert one.n_holes == 1
    assert np.allclose(one.hole_frame(0).p[:2], centre[:2])


@pytest.mark.parametrize("grid", [(0, 3), (3, 9)])
def test_a_bad_hole_grid_is_refused(grid: tuple[int, int]) -> None:
    with pytest.raises(ValidationError, match="hole_grid"):
        WorldConfig(hole_grid=grid)


def test_idle_screws_in_every_hole_stay_put() -> None:
    """24 screws placed, the arm held by gravity compensation: nothing moves, nothing engages."""
    w = World(WorldConfig(hole_grid=(4, 6)))
    for i in range(w.n_holes):
        w.place_screw(i)
    q0 = w.robot_state().q
    for _ in range(300):
        w.set_arm_torque(w.robot_state().gravity)
        w.step()
    states = w.screw_states()
    assert all(s.placed and not s.engaged and s.axial_force_n == 0.0 for s in states)
    assert all(s.depth_m == pytest.approx(2e-3, abs=1e-5) for s in states)
    assert np.abs(w.robot_state().q - q0).max() < 2e-3
    # the reported lateral offset is the bit tip's distance from each screw's axis
    tip = w.pose(w.site_C).p
    for i in (0, 7, 23):
        X = w.screw_frame(i)
        rel = tip - X.p
        z = X.R[:, 2]
        assert states[i].lateral_offset_m == pytest.approx(
            float(np.linalg.norm(rel - (rel @ z) * z)), abs=1e-4
        )


def test_torque_sensor_noise_is_one_normal_draw_per_tick() -> None:
    """tau_J noise: N(0, σ) per joint and tick from the world's own stream ([seed, 0x7A]),
    the same values a per-tick draw gives, across the blocks it is drawn in."""
    ft_off = FtSensorConfig(enabled=False)
    noisy = World(WorldConfig(torque_sensor_noise_nm=0.05, ft_sensor=ft_off), seed=5)
    exact = World(WorldConfig(torque_sensor_noise_nm=0.0, ft_sensor=ft_off), seed=5)
    rng = np.random.default_rng([5, 0x7A])
    for _ in range(1100):  # past the first block of draws
        a, b = noisy.robot_state(), exact.robot_state()
        expected = rng.normal(0.0, 0.05, N_ARM)
        assert np.allclose(a.tau_J - b.tau_J, expected, rtol=0, atol=1e-12)
        for w, st in ((noisy, b), (exact, b)):
            w.set_arm_torque(st.gravity)
            w.step()
