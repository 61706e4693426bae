"""The ``cotwin`` command line as a user runs it: a real subprocess, JSON on stdout."""

from __future__ import annotations

import json
import subprocess
import sys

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
    ):  # fmt: skip
        assert key in out
    assert out["advance_per_rev_mm"] == pytest.approx(1.0, rel=1e-3)
    assert out["self_locking"] and out["seated"] and out["cam_out"]
    assert out["coupling_error_mm"] < 0.05


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "insert", "--set", "table.tilt_deg=99"], "tilt_deg"),
        (["run", "insert", "--set", "nosuch.key=1"], "unknown config key"),
        (["run", "insert", "--set", "kf_z=abc"], "kf_S"),
        (["run", "insert", "--set", "novalue"], "KEY=VALUE"),
        (["compare", "--kf", "0,-1"], "K_f z values must be > 0"),
        (["sweep", "two-screws", "--seeds", "0"], "--seeds must be >= 1"),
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
