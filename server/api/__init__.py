"""REST routers: system (health, info, state), cell (buttons, screws, human force), config,
sim clock, run records, the replay of a recorded run and the control owner. Every route but
``/api/health`` depends on ``server.auth.authorise``."""

from server.api import (
    cell,
    config,
    control,
    outcomes,
    recording,
    replay,
    results,
    robot,
    runs,
    schema,
    scripted_runs,
    sim,
    system,
)

ROUTERS = (
    system.router,
    cell.router,
    results.router,
    outcomes.router,
    robot.router,
    config.router,
    sim.router,
    runs.router,
    scripted_runs.router,
    recording.router,
    replay.router,
    control.router,
    schema.router,
)
