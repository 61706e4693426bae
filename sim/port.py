"""The twin as a host (the server) sees it: :class:`TwinPort`, everything a host may call.

``sim.twin.Twin`` implements it; ``server`` types every twin it holds as a ``TwinPort`` and
uses nothing else (mypy checks the server against this Protocol, not against the Twin's
internals). Units and frames as in :mod:`sim.snapshot`: SI, vectors in X_B.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import JsonValue

if TYPE_CHECKING:
    import mujoco

    from sim.runs.record import Recording
    from sim.snapshot import Snapshot


@dataclass(frozen=True, slots=True)
class MjArrays:
    """Copies of the MuJoCo state the 3D view draws: ``qpos`` (nq,), ``qvel`` (nv,),
    ``mocap_pos`` (nmocap, 3) [m], ``mocap_quat`` (nmocap, 4) (w x y z), all in X_B."""

    qpos: NDArray[np.float64]
    qvel: NDArray[np.float64]
    mocap_pos: NDArray[np.float64]
    mocap_quat: NDArray[np.float64]


class TwinPort(Protocol):
    """What a host may do with a twin: step it, read it, command it (see ``sim.twin.Twin``).

    The commands raise :class:`sim.errors.CommandError` (bad values: the host's 422, with the
    field) or :class:`sim.errors.ConflictError` (not now: 409); the host maps them."""

    #: the control period [s] (from the model)
    dt: float
    #: the seed of the last reset
    seed: int

    @property
    def n_holes(self) -> int:
        """Threaded holes in the plate (``hole`` is 0 .. n_holes − 1)."""
        ...

    # the clock
    def step(self, n: int = 1) -> Snapshot: ...
    def advance(self, n: int = 1) -> None: ...
    def snapshot(self) -> Snapshot: ...
    def reset(self, seed: int | None = None) -> None: ...

    # the cell's commands
    def press(self, button: str, source: str = "api", cmd_id: str | None = None) -> None: ...
    def place_screw(
        self, hole: int | None = None, xy: tuple[float, float] | None = None
    ) -> int: ...
    def push(
        self,
        point: str,
        force: Sequence[float] | NDArray[np.float64],
        torque: Sequence[float] | NDArray[np.float64] | None = None,
        duration_s: float = 1.0,
    ) -> None: ...
    def couple(self, hole: int | None = None) -> int: ...
    def recover(self) -> None: ...
    def estop(self, source: str = "api") -> None: ...
    def set_gains(self, changes: Mapping[str, JsonValue]) -> dict[str, JsonValue]: ...
    def get_gains(self) -> dict[str, JsonValue]: ...

    # what the 3D view and the live recording read
    def mj_model(self) -> mujoco.MjModel: ...
    def mj_arrays(self) -> MjArrays: ...
    def record(self, recording: Recording) -> None: ...
    def stop_recording(self, recording: Recording) -> None: ...
