"""server.commands.execute: the command id it sets for the twin's decision (CURRENT_CMD_ID)."""

from __future__ import annotations

import contextvars
from collections.abc import Generator
from typing import Any

from server.commands import COMMANDS, CURRENT_CMD_ID, execute


class _Never:
    """An awaitable that never completes (the sim thread that has not answered yet)."""

    def __await__(self) -> Generator[None, None, None]:
        yield None


class _StuckRunner:
    latest = None

    def status(self) -> dict[str, Any]:
        return {"paused": False}

    def call(self, fn: Any, timeout_exc: Any) -> _Never:
        return _Never()


def test_a_command_discarded_unfinished_in_another_context_closes_cleanly() -> None:
    """A GO waiting for the sim thread, then closed from another context (what the garbage
    collector or a shutdown does with an abandoned coroutine): it closes without an error (it
    used to raise ValueError from resetting the command id in the wrong context, reported as
    an unraisable exception), while inside its own context the id is set for the twin."""
    args = COMMANDS["go"].args.model_validate({})
    ctx = contextvars.copy_context()
    coro = ctx.run(execute, _StuckRunner(), "go", args, ("body",), "cmd-7")  # type: ignore[arg-type]
    ctx.run(coro.send, None)  # runs up to the wait, with its id set in ctx
    assert ctx[CURRENT_CMD_ID] == "cmd-7"
    contextvars.Context().run(coro.close)  # no exception
    assert CURRENT_CMD_ID.get() is None
