"""schemathesis against a live server on the real Twin: every operation of the OpenAPI, with
bounded examples and all checks. No 5xx, no schema violation, and the sim still finite and
advancing afterwards."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from hypothesis.errors import Unsatisfiable
from schemathesis.config import SchemathesisConfig

from tests.server.conftest import OP_HEADERS, LiveServer, make_settings, real_twin_factory

#: examples per operation and generation mode: the default suite's run (about 15 s on two
#: cores) and the long one (``-m slow``)
EXAMPLES = 10
EXAMPLES_SLOW = 150

#: Rules JSON Schema cannot state, which the twin checks: for these operations a schema-valid
#: request may still be refused, but only with a 422 naming one of these fields (``value_error``
#: from the twin or a validator), checked by :func:`_refused_only_by_cross_field_rules`.
#: The norm of a push (``sim.operator.PUSH_MAX_N`` / ``PUSH_MAX_NM``), a table point that is
#: not over a hole, the gains' stable ranges and their combined tool-loop bounds (sim.gains).
CROSS_FIELD: dict[str, tuple[str, ...]] = {
    "POST /api/human/force": ("force", "torque"),
    "POST /api/screws": ("xy",),
    "PATCH /api/config/gains": ("*",),
    # a run's overrides are the scenario's dotted keys, checked against the cell config
    "POST /api/runs": ("overrides", "controller"),
    "POST /api/sweeps": ("*",),
    "GET /api/runs/{run_id}/telemetry": ("columns",),
}


def _refused_only_by_cross_field_rules(ctx: Any, response: Any, case: Any) -> None:
    allowed = CROSS_FIELD.get(case.operation.label)
    meta = case.meta
    if allowed is None or meta is None or not meta.generation.mode.is_positive:
        return
    if response.status_code != 422:
        return
    for item in response.json()["detail"]:
        loc = item["loc"]
        named = loc[1] if len(loc) > 1 else None
        ok = item["type"] == "value_error" and ("*" in allowed or named in allowed)
        assert ok, f"schema-valid request refused on {loc}: {item['msg']}"


#: schemathesis's statuses that reject invalid data, and 413: a schema-violating body over the
#: server's body limit (server/bodylimit.py) is refused before it is parsed
_REJECTED = [400, 401, 403, 404, 405, 406, 409, 413, 415, 422, 428, 429, "5xx"]
_CONFIG = SchemathesisConfig.from_dict(
    {"checks": {"negative_data_rejection": {"expected-statuses": _REJECTED}}}
)


@pytest.fixture(scope="module")
def st_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    tmp: Path = tmp_path_factory.mktemp("schemathesis")
    # no rate limit here (tests/server/test_limits.py has it): every case reaches the twin
    # scripted runs it starts go to one worker, on the local pool only (no Ray cluster here)
    settings = make_settings(tmp, command_rate_per_s=0.0, run_workers=1, run_executors=("local",))
    with LiveServer(settings, real_twin_factory()) as srv:
        yield srv


def _failures(srv: LiveServer, examples: int) -> tuple[dict[str, list[str]], dict[str, int]]:
    """Run every operation in both generation modes: the failures by operation (their first
    lines) and, by operation, how many answers were 2xx."""
    from hypothesis import given
    from schemathesis.generation import GenerationMode
    from schemathesis.specs.openapi.checks import positive_data_acceptance

    schema = schemathesis.openapi.from_url(f"{srv.url}/openapi.json", config=_CONFIG)
    found: dict[str, list[str]] = {}
    ok: dict[str, int] = {}
    for result in schema.get_all_operations():
        op = result.ok()
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):

            @given(case=op.as_strategy(generation_mode=mode))
            @settings(max_examples=examples, deadline=None, database=None,
                      suppress_health_check=list(HealthCheck))  # fmt: skip
            def run(case: Any) -> None:
                try:
                    special = case.operation.label in CROSS_FIELD
                    response = case.call_and_validate(
                        headers=OP_HEADERS,
                        excluded_checks=[positive_data_acceptance] if special else None,
                        additional_checks=[_refused_only_by_cross_field_rules] if special else None,
                    )
                    label = case.operation.label
                    ok[label] = ok.get(label, 0) + (200 <= response.status_code < 300)
                except (Exception, BaseExceptionGroup) as exc:  # FailureGroup: a group
                    text = " | ".join(str(exc).strip().splitlines()[:14])
                    found.setdefault(case.operation.label, []).append(text[:900])

            with contextlib.suppress(Unsatisfiable):  # nothing to make invalid (no body)
                run()
    return found, ok


def _conforms(srv: LiveServer, examples: int) -> None:
    failures, ok = _failures(srv, examples)
    report = {k: sorted(set(v)) for k, v in failures.items()}
    assert not report, "\n".join(f"{k}: {len(failures[k])} × {v}" for k, v in report.items())
    # the run reached the twin: most operations were carried out at least once (recover and
    # couple may only ever meet 409: nothing latched, no screw waiting)
    assert len(ok) >= 15 and sum(1 for n in ok.values() if n > 0) >= 12, ok
    _sim_finite_and_advancing(srv)


def test_api_conforms(st_server: LiveServer) -> None:
    _conforms(st_server, EXAMPLES)


@pytest.mark.slow
def test_api_conforms_long(st_server: LiveServer) -> None:
    _conforms(st_server, EXAMPLES_SLOW)


def _sim_finite_and_advancing(srv: LiveServer) -> None:
    """After the run: the sim resumes, its time grows, every number in the state is finite."""
    with httpx.Client(base_url=srv.url, headers=OP_HEADERS, timeout=30) as c:
        c.post("/api/recover")
        assert c.post("/api/sim/resume").status_code == 200
        t0 = c.get("/api/state").json()["sim_time_s"]
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            state = c.get("/api/state").json()
            if state["sim_time_s"] > t0 + 0.2:
                break
            time.sleep(0.05)
        assert state["sim_time_s"] > t0 + 0.2

        def numbers(x: Any) -> Iterator[float]:
            if isinstance(x, bool):
                return
            if isinstance(x, int | float):
                yield float(x)
            elif isinstance(x, dict):
                for v in x.values():
                    yield from numbers(v)
            elif isinstance(x, list):
                for v in x:
                    yield from numbers(v)

        assert all(math.isfinite(v) for v in numbers(state))
