"""What a run and a sweep are: typed, validated specs (pydantic, frozen).

A ``RunSpec`` names a scenario of :data:`sim.scenarios.REGISTRY`, the controller
(``adaptive`` | ``impedance``; ``None`` = the scenario's default), config overrides as dotted
keys (``kf_z``, ``controller.impedance.K_trans``, a scenario's own keys such as ``tail_s``) and
a seed. :func:`check_overrides` validates the overrides the way the scenario will apply them,
without building a Twin: unknown keys and bad values raise :class:`SpecError` naming the key.

A ``SweepSpec`` is a base run plus a grid (``{"kf_z": [0.001, 0.003], "seed": [0, 1, 2]}``;
the keys ``seed`` and ``controller`` set those fields, any other key is an override) or an
explicit list of override sets; :meth:`SweepSpec.expand` gives the runs in a stable order
(the grid's keys in the order given, the last key varying fastest).
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
)

from sim import scenarios

Controller = Literal["adaptive", "impedance"]
Scalar = StrictBool | StrictInt | StrictFloat | StrictStr
MAX_SEED = 2**31 - 1
MAX_SWEEP_RUNS = 1000


class SpecError(ValueError):
    """A run or sweep spec that cannot run: ``field`` names the offending key."""

    def __init__(self, field: str, msg: str) -> None:
        super().__init__(f"{field}: {msg}")
        self.field = field
        self.reason = msg


def _check_value(key: str, parser: type, value: Any) -> None:
    if parser is float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise SpecError(f"overrides.{key}", f"expected a number, got {value!r}") from None
        if not math.isfinite(v) or v < 0:
            raise SpecError(f"overrides.{key}", f"expected a finite number ≥ 0, got {value!r}")


def check_overrides(scenario: str, overrides: dict[str, Any], controller: str | None) -> None:
    """Validate ``overrides`` as ``scenario`` will apply them; raise :class:`SpecError`."""
    from sim.config import CellConfig, apply_overrides

    if scenario not in scenarios.REGISTRY:
        raise SpecError("scenario", f"unknown scenario {scenario!r}")
    if scenario == "screw-physics":
        if controller is not None:
            raise SpecError("controller", "screw-physics has no robot controller")
        from sim.scenarios.screw_physics import split_overrides

        try:
            split_overrides({k: str(v) for k, v in overrides.items()})
        except ValueError as exc:
            raise SpecError(_key_of(exc, overrides), str(exc)) from None
        return
    own = scenarios.own_keys(scenario)
    cell: dict[str, Any] = {}
    for key, value in overrides.items():
        if key == "controller":
            raise SpecError("overrides.controller", "set the controller in the spec's field")
        if key in own:
            _check_value(key, own[key], value)
        else:
            cell[key] = value
    if scenario == "two-screws" and overrides.get("rest_in") not in (None, "S1", "S2"):
        raise SpecError("overrides.rest_in", "must be S1 or S2")
    try:
        apply_overrides(CellConfig(), cell)
    except ValueError as exc:  # pydantic's ValidationError is a ValueError too
        raise SpecError(_key_of(exc, cell), str(exc).splitlines()[0]) from None


def _key_of(exc: BaseException, overrides: dict[str, Any]) -> str:
    """The override key (as the client spelled it) that ``exc`` is about."""
    from sim.config import resolve_key

    named: list[str] = []
    field = getattr(exc, "field", None)
    if isinstance(field, str):
        named.append(field)
    if isinstance(exc, ValidationError):
        named += [".".join(str(p) for p in e["loc"]) for e in exc.errors()]
    for key in overrides:
        full = resolve_key(key)
        if any(full == n or full.startswith(n + ".") or n.startswith(full) for n in named):
            return f"overrides.{key}"
    text = str(exc)
    for key in overrides:
        if repr(key) in text:
            return f"overrides.{key}"
    return "overrides"


class RunSpec(BaseModel):
    """One headless run: ``scenario`` + ``controller`` + ``overrides`` + ``seed``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: str = Field(examples=["insert"])
    controller: Controller | None = None
    overrides: dict[str, Scalar] = Field(default_factory=dict, examples=[{"kf_z": 0.003}])
    seed: StrictInt = Field(0, ge=0, le=MAX_SEED)
    tags: tuple[StrictStr, ...] = ()

    def check(self) -> RunSpec:
        """Raise :class:`SpecError` unless the scenario accepts these overrides."""
        check_overrides(self.scenario, dict(self.overrides), self.controller)
        return self

    def scenario_overrides(self) -> dict[str, str]:
        """The overrides as the scenario functions take them (strings, like ``--set``)."""
        out = {k: v if isinstance(v, str) else _text(v) for k, v in self.overrides.items()}
        if self.controller is not None:
            out["controller"] = self.controller
        return out


def _text(v: bool | int | float) -> str:
    return "true" if v is True else "false" if v is False else repr(v)


class SweepSpec(BaseModel):
    """Many runs of one scenario: a grid of values or an explicit list of override sets."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: str = Field(examples=["insert"])
    controller: Controller | None = None
    overrides: dict[str, Scalar] = Field(default_factory=dict)
    seed: StrictInt = Field(0, ge=0, le=MAX_SEED)
    grid: dict[str, list[Scalar]] = Field(
        default_factory=dict, examples=[{"kf_z": [0.001, 0.003], "seed": [0, 1]}]
    )
    cases: list[dict[str, Scalar]] = Field(default_factory=list)
    tags: tuple[StrictStr, ...] = ()

    def expand(self) -> list[RunSpec]:
        """The sweep's runs, validated, in a stable order; :class:`SpecError` naming the key."""
        for key, values in self.grid.items():
            if not values:
                raise SpecError(f"grid.{key}", "needs at least one value")
        combos: list[dict[str, Any]] = [
            dict(zip(self.grid, values, strict=True))
            for values in itertools.product(*self.grid.values())
        ] or [{}]
        if self.cases:
            combos = [{**c, **case} for c in combos for case in self.cases]
        if len(combos) > MAX_SWEEP_RUNS:
            raise SpecError("grid", f"{len(combos)} runs; at most {MAX_SWEEP_RUNS} in a sweep")
        runs = []
        for combo in combos:
            fields: dict[str, Any] = {
                "scenario": self.scenario,
                "controller": self.controller,
                "seed": self.seed,
                "overrides": dict(self.overrides),
                "tags": self.tags,
            }
            for key, value in combo.items():
                if key in ("seed", "controller"):
                    fields[key] = value
                else:
                    fields["overrides"][key] = value
            try:
                spec = RunSpec.model_validate(fields)
            except ValueError as exc:
                raise SpecError("grid", str(exc).splitlines()[-1].strip()) from None
            runs.append(spec.check())
        return runs
