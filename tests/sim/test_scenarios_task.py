"""Issue 4's claims on the real twin: the Fig. 7 two-screw run, REST mid-run, a seed sweep."""

from __future__ import annotations

import pytest

from sim.scenarios.sweep import sweep
from sim.scenarios.two_screws import run as two_screws


def test_two_screws_end_to_end() -> None:
    r = two_screws(seed=0)
    assert r["success"], r["failure"]
    assert r["fsm_trace"] == ["S1", "S2", "S1", "S2", "S3"]
    for s in r["screws"]:
        assert s["seated"]
        assert s["peak_force_z_n"] < 100.0  # under the damage limit
        assert s["detection_error_mm"] < 2.0
        assert s["normal_error_deg"] < 2.0
        assert s["human_correction_mm"] > 0.0  # the operator coupled the bit by touch
    assert r["force_curve_similarity"] > 0.7  # the two screws' S2 force curves are alike
    assert r["collision_ticks"] == 0


@pytest.mark.parametrize("rest_in", ["S1", "S2"])
def test_rest_mid_run_then_resume(rest_in: str) -> None:
    r = two_screws({"rest_in": rest_in}, seed=1)
    assert r["success"], r["failure"]
    assert r["rest_at_rest"]
    trace = r["fsm_trace"]
    i = trace.index("S3")
    assert trace[i - 1] == rest_in  # REST from that state went to S3 at once
    assert trace[-1] == "S3" and trace.count("S2") >= 2
    assert all(s["seated"] for s in r["screws"])  # the interrupted screw was driven on
    assert r["collision_ticks"] == 0


def test_sweep_over_vision_noise() -> None:
    """Over 20 seeds at least 19 succeed (issue 4); the failures say why."""
    r = sweep("two-screws", 20)
    assert r["success_rate"] >= 0.95, r["failures"]
    assert all(f["cause"] for f in r["failures"])


def test_two_screws_on_a_plate_tilted_15_degrees() -> None:
    r = two_screws({"table.tilt_deg": "15"}, seed=2)
    assert r["success"], r["failure"]
    for s in r["screws"]:
        assert s["normal_error_deg"] < 2.0
        assert s["detection_error_mm"] < 2.0
