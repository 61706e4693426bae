"""REST routers: system (health, info, state), cell (buttons, screws, human force), config,
sim clock, and run records. Every route depends on ``server.auth.authorise``."""

from server.api import cell, config, runs, scripted_runs, sim, system

ROUTERS = (
    system.router,
    cell.router,
    config.router,
    sim.router,
    runs.router,
    scripted_runs.router,
)
