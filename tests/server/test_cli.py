"""The ``cotwin`` command line as a user runs it: a real subprocess, JSON on stdout."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

COTWIN = [sys.executable, "-m", "server.cli"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*COTWIN, *args], capture_output=True, text=True, timeout=300)


def test_screw_physics_json_contract() -> None:
    p = _run("run", "screw-physics", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)  # exactly one JSON object on stdout
    for key in (
        "advance_per_rev_mm", "self_locking", "rundown_torque_nm", "seated", "seat_depth_mm",
        "clutch_slip_torque_nm", "cam_out", "coupling_error_mm", "sim_time_s", "wall_time_s",
        "contact_losses_per_rundown", "net_axial_vs_reaction_err", "seat_overtravel_mm",
        "tunnel_depth_mm", "engagement", "cam_out_causes",
    ):  # fmt: skip
        assert key in out
    assert out["advance_per_rev_mm"] == pytest.approx(1.0, rel=2e-3)
    assert out["self_locking"] and out["seated"] and out["cam_out"]
    assert out["cam_out_causes"] == ["shallow"] and not out["cam_out_at_40n"]
    assert out["coupling_error_mm"] < 0.05
    assert out["contact_losses_per_rundown"] == 0
    assert out["net_axial_vs_reaction_err"] < 1e-3
    assert 0.0 <= out["seat_overtravel_mm"] < 0.25  # the head stops at its seat
    assert out["engagement"] == "engaged"


def _physics(*sets: str) -> dict[str, object]:
    args = [a for s in sets for a in ("--set", s)]
    p = _run("run", "screw-physics", "--json", *args)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)  # type: ignore[no-any-return]


def test_screw_physics_set_is_honoured() -> None:
    """One run with a key of each group (drill, screw, rig), each away from its default and
    each seen in a measured figure; what each setting does to the physics is tested
    in-process (tests/sim/test_screw.py), so one subprocess shows ``--set`` reaches all three."""
    out = _physics("drill.clutch_torque_nm=1.6", "screw.pitch_m=0.00125", "rig.rundown_force_n=60")
    assert out["clutch_slip_torque_nm"] == pytest.approx(1.6, rel=0.03)  # measured (1.2 default)
    assert out["advance_per_rev_mm"] == pytest.approx(1.25, rel=2e-3)  # measured (1.0 default)
    # the bit's push on the screw, from the contact forces, as it engages (30 N default)
    assert out["engage_peak_axial_n"] == pytest.approx(60.0, rel=0.05)
    assert out["engagement"] == "engaged" and out["seated"]


@pytest.mark.parametrize("key", ["kf_z=0.1", "rig.nosuch=1", "table.tilt_deg=5"])
def test_screw_physics_refuses_keys_it_does_not_use(key: str) -> None:
    p = _run("run", "screw-physics", "--json", "--set", key)
    assert p.returncode == 2
    assert repr(key.split("=")[0]) in p.stderr
    assert p.stdout == ""


def test_screw_physics_lists_its_keys() -> None:
    p = _run("run", "screw-physics", "--list-keys")
    assert p.returncode == 0
    assert "rig.lateral_offset_mm = 0.0" in p.stdout
    assert "drill.clutch_torque_nm = 1.2" in p.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "insert", "--set", "table.tilt_deg=99"], "tilt_deg"),
        (["run", "insert", "--set", "nosuch.key=1"], "unknown config key"),
        (["run", "insert", "--set", "kf_z=abc"], "kf_S"),
        (["run", "insert", "--set", "novalue"], "KEY=VALUE"),
        (["compare", "--kf", "0,-1"], "K_f z values must be > 0"),
        (["sweep", "two-screws", "--seeds", "0"], "--seeds must be >= 1"),
        (["sweep", "insert", "--grid", "nokey=1,2"], "overrides.nokey"),
        (["run", "insert", "--record", "out.txt"], "--record: the file must end in one of"),
        (["sweep", "insert", "--grid", "kf_z=0.001,-1"], "overrides.kf_z"),
        (["sweep", "insert", "--grid", "kf_z"], "--grid expects KEY=V1,V2"),
        (["sweep", "insert", "--grid", "seed=0", "--executor", "dask"], "invalid choice"),
    ],
)
def test_bad_input_is_a_message_not_a_traceback(args: list[str], message: str) -> None:
    p = _run(*args)
    assert p.returncode == 2
    assert message in p.stderr
    assert "Traceback" not in p.stderr
    assert p.stdout == ""


def test_list_keys() -> None:
    p = _run("run", "insert", "--list-keys")
    assert p.returncode == 0
    assert "world.table.tilt_deg = 0.0" in p.stdout
    assert "kf_z -> planner.kf_S.2" in p.stdout


def test_run_records_its_telemetry_to_csv_and_mcap(tmp_path: Path) -> None:
    csv_path, mcap_path = tmp_path / "insert.csv", tmp_path / "insert.mcap"
    p = _run(
        "run", "insert", "--json", "--set", "tail_s=0.3",
        "--record", str(csv_path), "--record", str(mcap_path), "--record-hz", "50",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    lines = csv_path.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("t [s],q.0 [rad]")
    assert abs((len(lines) - 1) - summary["sim_time_s"] * 50) <= 2
    assert mcap_path.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_runs_against_a_local_store(tmp_path: Path) -> None:
    """CLI parity (issue 12): submit executes and records a run; list, show and export read it
    back; a bad key exits 2 naming it, and nothing is recorded for it."""
    db = str(tmp_path / "runs.db")
    p = _run("runs", "--db", db, "submit", "insert", "--set", "tail_s=0.3", "--tag", "cli")
    assert p.returncode == 0, p.stderr
    run = json.loads(p.stdout)
    assert run["status"] == "done" and run["summary"]["screw_seated"] is True
    assert run["overrides"] == {"tail_s": 0.3} and run["tags"] == ["cli"]
    listed = json.loads(_run("runs", "--db", db, "list", "--tag", "cli").stdout)
    assert [r["id"] for r in listed] == [run["id"]]
    shown = json.loads(_run("runs", "--db", db, "show", str(run["id"])).stdout)
    assert shown["summary"] == run["summary"]
    out = tmp_path / "r.csv"
    p = _run("runs", "--db", db, "export", str(run["id"]), "--format", "csv", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert out.read_text(encoding="utf-8").startswith("t [s],")
    bad = _run("runs", "--db", db, "submit", "insert", "--set", "nokey=1")
    assert bad.returncode == 2 and "overrides.nokey" in bad.stderr and "Traceback" not in bad.stderr
    assert len(json.loads(_run("runs", "--db", db, "list").stdout)) == 1
