"""Every REST route on the real Twin, including the refusals (422 naming the field)."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient


def _loc(resp: Any) -> list[list[Any]]:
    assert resp.status_code == 422, resp.text
    detail = resp.json()["detail"]
    assert all({"loc", "msg", "type"} <= set(d) for d in detail)
    return [d["loc"] for d in detail]


def test_health_info_and_state(client: TestClient) -> None:
    h = client.get("/api/health")
    assert h.status_code == 200
    body = h.json()
    assert body["status"] == "ok"
    assert body["runner"]["running"] is True
    info = client.get("/api/info").json()
    assert info["dt"] == pytest.approx(0.001)
    assert "go" in info["commands"] and "push" in info["commands"]
    st = client.get("/api/state").json()
    assert isinstance(st["fsm_state"], str)
    assert st["sim_time_s"] >= 0.0
    for key in ("F_ext_T", "F_ext_E", "F_H", "screws", "t_wall_tick"):
        assert key in st


def test_static_gui_and_docs(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200 and "data-testid" in page.text
    assert client.get("/src/main.js").status_code == 200
    assert client.get("/src/style.css").status_code == 200
    assert client.get("/vendor/uplot/uPlot.esm.js").status_code == 200
    docs = client.get("/docs")
    assert docs.status_code == 200
    # Swagger UI from the local swagger-ui-dist, nothing from a CDN: /docs works offline
    assert "/vendor/swagger-ui/swagger-ui-bundle.js" in docs.text
    assert "http" not in docs.text.replace("http-equiv", "")
    assert client.get("/vendor/swagger-ui/swagger-ui-bundle.js").status_code == 200
    assert client.get("/vendor/swagger-ui/swagger-ui.css").status_code == 200
    paths = client.get("/openapi.json").json()["paths"]
    for p in ("/api/buttons/go", "/api/screws", "/api/human/force", "/api/sim/speed"):
        assert p in paths


def test_buttons(client: TestClient) -> None:
    r = client.post("/api/buttons/rest")
    assert r.status_code == 200, r.text
    assert r.json()["confirmed"] == "BUTTON_REST"
    r = client.post("/api/buttons/go", json={"source": "api"})
    assert r.status_code == 200, r.text
    assert r.json()["confirmed"] == "BUTTON_GO"
    assert isinstance(r.json()["fsm_state"], str)
    assert _loc(client.post("/api/buttons/go", json={"sorce": "typo"})) == [["body", "sorce"]]


def test_place_screw(client: TestClient) -> None:
    r = client.post("/api/screws", json={"hole": 1})
    assert r.status_code == 200, r.text
    assert r.json()["result"] == 1
    again = client.post("/api/screws", json={"hole": 1})
    assert again.status_code == 409, again.text
    assert "already" in again.json()["detail"][0]["msg"]
    assert _loc(client.post("/api/screws", json={"hole": 999})) == [["body", "hole"]]
    assert _loc(client.post("/api/screws", json={})) == [["body"]]
    assert _loc(client.post("/api/screws", json={"hole": 0, "x": 0.5, "y": 0.0})) == [["body"]]
    assert _loc(client.post("/api/screws", json={"x": 0.5})) == [["body"]]
    assert _loc(client.post("/api/screws", json={"hole": "two"})) == [["body", "hole"]]


def test_human_force(client: TestClient) -> None:
    ok = {"point": "flange", "force": [0.0, 0.0, 5.0], "torque": [0, 0, 0], "duration_s": 0.1}
    r = client.post("/api/human/force", json=ok)
    assert r.status_code == 200, r.text
    r = client.post("/api/human/force", json={**ok, "point": "tool"})
    assert r.status_code == 200, r.text
    bad: list[tuple[dict[str, Any], list[Any]]] = [
        ({**ok, "force": [1.0, 2.0]}, ["body", "force"]),
        ({**ok, "force": [1000.0, 0.0, 0.0]}, ["body", "force"]),
        ({**ok, "torque": [0.0, 0.0, 100.0]}, ["body", "torque"]),
        ({**ok, "duration_s": 0.0}, ["body", "duration_s"]),
        ({**ok, "duration_s": 3600.0}, ["body", "duration_s"]),
        ({**ok, "point": "elbow"}, ["body", "point"]),
    ]
    for body, loc in bad:
        assert loc in _loc(client.post("/api/human/force", json=body)), body
    nan = '{"point": "flange", "force": [NaN, 0, 0], "duration_s": 0.1}'
    r = client.post("/api/human/force", content=nan, headers={"content-type": "application/json"})
    assert ["body", "force", 0] in _loc(r)


def test_human_couple(client: TestClient) -> None:
    """The simulated hand couples the bit: refused with the field when it cannot."""
    r = client.post("/api/human/couple", json={"hole": 5})  # no screw there
    assert r.status_code == 409, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "hole"]
    assert "no screw" in r.json()["detail"][0]["msg"]
    assert _loc(client.post("/api/human/couple", json={"hole": -1})) == [["body", "hole"]]
    assert _loc(client.post("/api/human/couple", json={"hole": 0, "extra": 1})) == [
        ["body", "extra"]
    ]


def test_gains_read_and_validated(client: TestClient) -> None:
    g = client.get("/api/config/gains")
    assert g.status_code == 200, g.text
    assert isinstance(g.json(), dict) and g.json()
    assert "impedance" in g.json()["controller"]
    r = client.patch("/api/config/gains", json={"impedance": {"K_trans": 800.0}})
    assert r.status_code == 200, r.text
    assert r.json()["result"]["impedance"]["K_trans"] == 800.0
    g = client.get("/api/config/gains").json()
    assert g["controller"]["impedance"]["K_trans"] == 800.0
    assert _loc(client.patch("/api/config/gains", json={"no_such_gain": 1.0})) == [
        ["body", "no_such_gain"]
    ]
    locs = _loc(client.patch("/api/config/gains", json={"impedance.K_trans": -1.0}))
    assert locs[0][0] == "body" and locs[0][-1] == "K_trans"
    assert _loc(client.patch("/api/config/gains", json={})) == [["body"]]
    client.patch("/api/config/gains", json={"impedance.K_trans": 1000.0})


def test_sim_clock(client: TestClient) -> None:
    r = client.post("/api/sim/pause")
    assert r.status_code == 200 and r.json()["result"]["paused"] is True
    t0 = client.get("/api/state").json()["sim_time_s"]
    r = client.post("/api/sim/step", json={"n": 5})
    assert r.status_code == 200, r.text
    assert client.get("/api/state").json()["sim_time_s"] == pytest.approx(t0 + 0.005, abs=1e-9)
    client.post("/api/sim/step")
    assert client.get("/api/state").json()["sim_time_s"] == pytest.approx(t0 + 0.006, abs=1e-9)
    assert _loc(client.post("/api/sim/step", json={"n": 0})) == [["body", "n"]]
    assert client.post("/api/sim/speed", json={"factor": 2}).status_code == 200
    assert client.post("/api/sim/speed", json={"factor": "max"}).json()["result"]["speed"] is None
    assert _loc(client.post("/api/sim/speed", json={"factor": 0.01})) == [["body", "factor"]]
    assert ["body", "factor"] in _loc(client.post("/api/sim/speed", json={"factor": "fast"}))
    assert client.post("/api/sim/speed", json={"factor": 1.0}).status_code == 200
    r = client.post("/api/sim/resume")
    assert r.status_code == 200 and r.json()["result"]["paused"] is False


def test_reset_and_run_records(client: TestClient) -> None:
    before = client.get("/api/health").json()["runner"]["generation"]
    r = client.post("/api/sim/reset", json={"seed": 1})
    assert r.status_code == 200, r.text
    assert client.get("/api/health").json()["runner"]["generation"] == before + 1
    assert _loc(client.post("/api/sim/reset", json={"seed": -1})) == [["body", "seed"]]
    client.post("/api/buttons/rest")
    runs = client.get("/api/runs").json()
    assert len(runs) >= 2
    events = client.get(f"/api/runs/{runs[0]['id']}/events").json()
    kinds = {e["kind"] for e in events}
    assert "command" in kinds
    assert any(e["data"].get("name") == "rest" for e in events if e["kind"] == "command")
    assert client.get("/api/runs/999999/events").status_code == 404
