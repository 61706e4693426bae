"""``cotwin run abuse``: every case ends held or in a reflex with a cause, and nothing leaves
physics (the issue's criterion, checked row by row, not only through ``all_safe``)."""

from __future__ import annotations

import pytest

from sim.scenarios import abuse


@pytest.fixture(scope="module")
def result() -> dict:  # type: ignore[type-arg]
    return abuse.run({}, seed=0)


def test_every_case_is_safe(result: dict) -> None:  # type: ignore[type-arg]
    rows = {r["case"]: r for r in result["cases"]}
    assert set(rows) == set(abuse.cases())
    for name, r in rows.items():
        assert r["finite"], name
        assert r["max_penetration_mm"] <= 2.0, name
        assert r["max_joint_limit_violation_rad"] <= 0.01, name
        assert r["outcome"] in ("held", "reflex"), name
        if r["outcome"] == "reflex":
            cause = r["cause"].split(":")[0]
            assert cause in ("joint_position_limit", "joint_velocity_limit", "cartesian_speed",
                             "torque_limit", "collision", "ft_range"), name  # fmt: skip
    assert result["all_safe"] is True


def test_the_cases_end_the_way_the_cell_should(result: dict) -> None:  # type: ignore[type-arg]
    rows = {r["case"]: r for r in result["cases"]}
    # refused outright, nothing moved
    k = rows["K_trans_1e7"]
    assert k["outcome"] == "held" and k["cause"].startswith("refused")
    assert k["tcp_speed_max_m_s"] < 0.01
    # the bit meets the table or plate: the collision reflex, not a pass-through
    for name in ("table_push_200N", "drag_0.5m_5s"):
        assert rows[name]["cause"].startswith("collision"), name
    # an impact beyond the Mini45's range saturates it
    assert rows["spike_1000N_50ms"]["cause"].startswith("ft_range")
    # the drag spring is capped, and so is the F_H estimate that follows it
    assert rows["drag_0.5m_5s"]["applied_n"] <= 60.0 + 1e-6
    assert rows["drag_0.5m_5s"]["max_F_H_est_n"] < 75.0
    # a drive nobody coupled is not seated, and the screw stays queued
    g = rows["go_without_coupling"]
    assert g["outcome"] == "held" and "seated=False" in g["cause"] and "queued=True" in g["cause"]
    # a hard push on the drill's handle back-drives the 12 N·m wrist: a reflex
    assert rows["tool_150N_-z"]["outcome"] == "reflex"
