"""Refusals: the one exception hierarchy for commands the twin will not take.

* :class:`CommandError` (a ``ValueError``): the request's values are wrong; ``field`` names the
  argument at fault as a dotted key (``"hole"``, ``"controller.impedance.K_trans"``), a path
  (``("impedance", "K_trans")``) or None.
  The web service answers 422 with that field and the message as the reason.
* :class:`ConflictError`: the request is well formed but the cell's state does not allow it now
  (a hole that already has a screw, nothing to recover from, a latched reflex): 409.

Anything else a command raises is a bug, not a refusal (the service answers 500 with a trace id).
No web code here: the server maps these classes, never their messages.
"""

from __future__ import annotations


class CommandError(ValueError):
    """A command the twin refuses because of its values; says why and names ``field``."""

    conflict = False  # True on ConflictError: the state, not the values, is at fault

    def __init__(self, message: str, field: str | tuple[str | int, ...] | None = None) -> None:
        super().__init__(message)
        self.field = field


class ConflictError(CommandError):
    """A valid command that clashes with the cell's current state (try again later)."""

    conflict = True
