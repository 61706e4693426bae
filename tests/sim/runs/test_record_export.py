"""Recorded telemetry (issue 12): a run recorded at 100 Hz is the same run (recording reads,
never draws noise or steps), and its CSV, MCAP (read back with the mcap reader) and PNG hold
what they say."""

from __future__ import annotations

import csv
import io
import json
from typing import Any

import numpy as np
import pytest

from sim.runs.execute import RunResult, deterministic, execute
from sim.runs.export import to_csv, to_mcap, to_png
from sim.runs.record import COLUMNS, load

SPEC = {"scenario": "insert", "overrides": {"tail_s": 0.5}, "seed": 3}


@pytest.fixture(scope="module")
def runs() -> dict[str, RunResult]:
    return {"plain": execute(SPEC), "recorded": execute(SPEC, record_hz=100.0)}


def test_recording_does_not_change_the_run(runs: dict[str, RunResult]) -> None:
    plain, rec = runs["plain"], runs["recorded"]
    assert plain.status == rec.status == "done"
    assert plain.telemetry is None and rec.telemetry is not None
    assert plain.summary is not None and rec.summary is not None
    assert deterministic(plain.summary) == deterministic(rec.summary)


def test_samples_are_at_the_record_rate_over_the_whole_run(runs: dict[str, RunResult]) -> None:
    rec = runs["recorded"]
    assert rec.telemetry is not None and rec.sim_time_s is not None
    cols, meta = load(rec.telemetry)
    t = cols["t"]
    assert meta["rate_hz"] == 100.0
    assert np.allclose(np.diff(t)[1:], 0.01, atol=1.5e-3)
    assert abs(len(t) - rec.sim_time_s * 100) <= 2
    assert t[-1] == pytest.approx(rec.sim_time_s, abs=0.011)
    # the recorded screw went in: its depth reaches the summary's final depth
    assert rec.summary is not None
    assert np.nanmax(cols["screw.depth_mm"]) == pytest.approx(
        rec.summary["screw_depth_mm"], abs=0.05
    )
    assert set(meta["fsm_states"]) >= {"IDLE"}


def test_csv_has_a_header_with_units_and_one_row_per_sample(runs: dict[str, RunResult]) -> None:
    assert runs["recorded"].telemetry is not None
    cols, meta = load(runs["recorded"].telemetry)
    rows = list(csv.reader(io.StringIO(to_csv(cols, meta))))
    header, body = rows[0], rows[1:]
    assert header[0] == "t [s]" and "F_ext_T.z [N]" in header and "F_H.rz [N·m]" in header
    assert "q.6 [rad]" in header and "E.x [m]" in header and "fsm_state" in header
    assert len(header) == len(COLUMNS)
    assert len(body) == len(cols["t"])
    i = header.index("F_ext_T.z [N]")
    assert float(body[-1][i]) == cols["F_ext_T.z"][-1]
    assert body[0][header.index("fsm_state")] in meta["fsm_states"]


def test_mcap_reads_back_with_foxglove_schemas_and_ordered_times(
    runs: dict[str, RunResult],
) -> None:
    from mcap.reader import make_reader

    assert runs["recorded"].telemetry is not None
    cols, meta = load(runs["recorded"].telemetry)
    reader = make_reader(io.BytesIO(to_mcap(cols, meta)))
    summary = reader.get_summary()
    assert summary is not None
    topics = {c.topic: c for c in summary.channels.values()}
    schemas = {topics[t].schema_id: summary.schemas[topics[t].schema_id].name for t in topics}
    assert {
        "/joint_state",
        "/X_C",
        "/x_c",
        "/x_p",
        "/F_ext_T",
        "/F_ext_E",
        "/F_H",
        "/E",
        "/x_d",
        "/x_q",
        "/drill",
        "/screw",
        "/fsm/state",
        "/fsm/events",
    } == set(topics)
    assert schemas[topics["/X_C"].schema_id] == "foxglove.PoseInFrame"
    assert schemas[topics["/fsm/events"].schema_id] == "foxglove.Log"
    assert all(summary.schemas[s].encoding == "jsonschema" for s in summary.schemas)
    counts: dict[str, int] = {}
    last = -1
    first: dict[str, Any] = {}
    for _schema, channel, message in reader.iter_messages(log_time_order=False):
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert message.log_time >= last
        last = message.log_time
        first.setdefault(channel.topic, json.loads(message.data))
    n = len(cols["t"])
    assert counts["/joint_state"] == counts["/F_ext_T"] == counts["/fsm/state"] == n
    assert counts.get("/fsm/events", 0) == len(meta["events"]) > 0
    js = first["/joint_state"]
    assert len(js["position"]) == 7 and js["position"][0] == cols["q.0"][0]
    pose = first["/X_C"]["pose"]
    q = pose["orientation"]
    assert q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0)
    assert first["/F_ext_T"]["force"]["z"] == cols["F_ext_T.z"][0]


def test_png_is_an_image(runs: dict[str, RunResult]) -> None:
    import matplotlib.image as mpimg

    assert runs["recorded"].telemetry is not None
    cols, _meta = load(runs["recorded"].telemetry)
    png = to_png(cols, "insert")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(io.BytesIO(png), format="png")
    assert img.shape[0] > 300 and img.shape[1] > 500


def test_a_replay_puts_the_cell_back_in_the_recorded_state(runs: dict[str, RunResult]) -> None:
    """Replaying writes the recorded qpos/mocap: the bit tip's pose from the replayed state is the
    recorded X_C column (the columns were read from the live run, the replay forwards its own
    model built from the recorded world config), and a time between samples shows the sample
    before it."""
    import mujoco

    from sim.runs.replay import Replay

    blob = runs["recorded"].telemetry
    assert blob is not None
    rp = Replay(blob)
    d = mujoco.MjData(rp.model)
    tcp = mujoco.mj_name2id(rp.model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    cols = rp.columns
    worst = 0.0
    for i in range(0, rp.t.size, 5):
        assert rp.apply(d, float(rp.t[i])) == i
        rec = np.array([cols["X_C.x"][i], cols["X_C.y"][i], cols["X_C.z"][i]])
        worst = max(worst, float(np.linalg.norm(d.site_xpos[tcp] - rec)))
    assert worst < 1e-9
    between = 0.5 * float(rp.t[10] + rp.t[11])
    assert rp.index(between) == 10 and rp.index(-5.0) == 0 and rp.index(1e9) == rp.t.size - 1
    # the last sample shows the run's end as the scenario reported it
    summary = runs["recorded"].summary
    assert summary is not None
    r = rp.readout(rp.t.size - 1)
    assert r["screw_depth_mm"] == pytest.approx(summary["screw_depth_mm"], abs=0.05)
    assert r["t"] == pytest.approx(runs["recorded"].sim_time_s, abs=0.011)


def test_a_recording_without_state_cannot_be_replayed() -> None:
    from sim.runs.record import Recording
    from sim.runs.replay import Replay, ReplayError

    with pytest.raises(ReplayError, match="no 3D state"):
        Replay(Recording().to_npz())


def test_a_recording_of_another_cell_version_is_refused_with_the_reason(
    runs: dict[str, RunResult],
) -> None:
    """A world config the model no longer takes, or state arrays of the wrong shape: a clear
    refusal (the server's 409), never another exception."""
    from sim.runs.replay import Replay, ReplayError

    blob = runs["recorded"].telemetry
    assert blob is not None
    with np.load(io.BytesIO(blob), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))

    def variant(**change: Any) -> bytes:
        out = io.BytesIO()
        np.savez_compressed(out, **{**arrays, **change})
        return out.getvalue()

    old_world = np.array(json.dumps({**meta, "world": {"old_key": 1}}))
    with pytest.raises(ReplayError, match="cannot be replayed: ValidationError"):
        Replay(variant(meta=old_world))
    with pytest.raises(ReplayError, match="no samples"):
        Replay(variant(qpos=arrays["qpos"][:, 0]))
    with pytest.raises(ReplayError, match="operator poses"):
        Replay(variant(mocap=arrays["mocap"][:-1]))


def test_recordings_are_read_one_thread_at_a_time(
    runs: dict[str, RunResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    """np.load's header parsing (ast) was not thread-safe on CPython 3.11.7: the server once
    answered a Compare's two parallel reads with "SystemError: AST constructor recursion depth
    mismatch". Four threads reading a recording never load at once."""
    import threading
    import time

    import sim.runs.record as record

    blob = runs["recorded"].telemetry
    assert blob is not None
    active, most = [0], [0]
    guard = threading.Lock()
    real_load = np.load

    def slow_load(*args: Any, **kwargs: Any) -> Any:
        with guard:
            active[0] += 1
            most[0] = max(most[0], active[0])
        time.sleep(0.02)  # long enough for the other threads to come in if they can
        with guard:
            active[0] -= 1
        return real_load(*args, **kwargs)

    monkeypatch.setattr(record.np, "load", slow_load)
    got: list[int] = []
    threads = [
        threading.Thread(target=lambda: got.append(len(load(blob)[0]["t"]))) for _ in range(4)
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert most[0] == 1
    assert len(got) == 4 and len(set(got)) == 1 and got[0] > 0
