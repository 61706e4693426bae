"""Per-screw results (server.screw_results: the twin's own, sim.screw_results) and their route."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.frames import Frame
from server.screw_results import results_of
from sim.screw_results import ScrewResults
from sim.snapshot import blank
from tests.server.conftest import OP_HEADERS, VIEWER_HEADERS, make_settings


def test_the_adapter_serves_the_twins_results() -> None:
    res = ScrewResults()
    res.start("screw-2", 2, 2.0, cam_outs=0)
    res.tick(np.array([3.0, 4.0, 0.0, 0, 0, 0]), np.array([0.0, 0.0, 2.0, 0, 0, 0]), 1)
    res.end(3.5, True)
    rec = res.record([(2, 0.010), (4, 0.0)], 5.0)
    snap = dataclasses.replace(blank(4.0), screw_results=rec)
    frame = Frame(seq=1, generation=3, snapshot=snap, data={}, t_wall_tick=0.0, sim_time_s=4.0,
                  paused=False, speed=1.0, rtf=1.0)  # fmt: skip
    out = results_of(frame)
    assert out["generation"] == 3 and out["filter_hz"] == 5.0
    two, four = out["screws"]
    assert two["id"] == "screw-2" and two["outcome"] == "seated"
    assert two["peak_force_raw_n"] == pytest.approx(5.0)  # |(3, 4, 0)|
    assert two["peak_force_filtered_n"] == pytest.approx(2.0)
    assert two["time_to_seat_s"] == pytest.approx(1.5)
    assert two["depth_mm"] == pytest.approx(10.0) and two["cam_outs"] == 1
    assert four["outcome"] == "placed" and four["peak_force_raw_n"] is None
    assert not out["summary"]["done"] and out["summary"]["seated"] == 1


def test_the_route(tmp_path: Path, fake_twin: Any) -> None:
    app = create_app(make_settings(tmp_path), twin_factory=fake_twin)
    with TestClient(app) as c:
        r = c.get("/api/screws/results", headers=VIEWER_HEADERS)
        assert r.status_code == 200, r.text
        assert r.json()["screws"] == [] and r.json()["summary"]["placed"] == 0
        assert c.get("/api/screws/results").status_code == 401
        assert c.get("/api/screws/results", headers=OP_HEADERS).status_code == 200


def test_joint_limits_of_the_model() -> None:
    import mujoco

    from server.api.robot import joint_limits

    xml = """<mujoco><compiler angle="radian"/><worldbody><body>
      <joint name="joint1" range="-2 3" limited="true"/>
      <geom size="0.1"/><body><joint name="joint2"/><geom size="0.1"/></body></body>
      </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    assert joint_limits(model) == [
        {"name": "joint1", "min_rad": -2.0, "max_rad": 3.0},
        {"name": "joint2", "min_rad": None, "max_rad": None},
    ]
