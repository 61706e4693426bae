"""Event records of bounded size, and the key under which identical events collapse.

Whatever a client sends ends up in a command record (its arguments, the refusal's message), so
a record is cut down before it is queued for the store: at most ``MAX_NODES`` values in all
(containers and leaves), strings and keys cut to ``MAX_STR`` characters, containers to
``MAX_ITEMS`` entries and ``MAX_DEPTH`` levels; what was cut is said in place (``"…(+N)"``
markers) and the record gets ``"_truncated": true``. The work is bounded by those limits, not by
the payload's size (a 10 MB argument costs as much as a 10 kB one). The JSON text written is at
most ``MAX_BYTES`` (a summary with its head replaces anything longer).

Two records are *identical* when their kind and data agree apart from the fields that differ
at every occurrence (``seq``, ``t``): the store then counts a repeat instead of adding a row.
"""

from __future__ import annotations

import itertools
import json
import math
from typing import Any

MAX_STR = 200
MAX_ITEMS = 32
MAX_DEPTH = 6
MAX_NODES = 256
MAX_BYTES = 8192
VOLATILE = frozenset({"seq", "t"})


def dumps(obj: Any) -> str:
    return json.dumps(obj, default=str, separators=(",", ":"))


class _Budget:
    def __init__(self) -> None:
        self.left = MAX_NODES
        self.cut = False


def _cut_str(s: str, budget: _Budget) -> str:
    if len(s) <= MAX_STR:
        return s
    budget.cut = True
    return f"{s[:MAX_STR]}…(+{len(s) - MAX_STR} chars)"


def _bound(obj: Any, depth: int, budget: _Budget) -> Any:
    budget.left -= 1
    if isinstance(obj, str):
        return _cut_str(obj, budget)
    if obj is None or isinstance(obj, bool | int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else str(obj)
    if isinstance(obj, dict | list | tuple | set | frozenset):
        n = len(obj)
        if depth >= MAX_DEPTH or budget.left <= 0:
            budget.cut = True
            return f"…({type(obj).__name__} of {n})"
        if isinstance(obj, dict):
            out: dict[str, Any] = {}
            for k, v in itertools.islice(obj.items(), MAX_ITEMS):
                if budget.left <= 0:
                    break
                out[_cut_str(str(k), budget)] = _bound(v, depth + 1, budget)
            if len(out) < n:
                budget.cut = True
                out["…"] = f"+{n - len(out)} keys"
            return out
        items: list[Any] = []
        for v in itertools.islice(obj, MAX_ITEMS):
            if budget.left <= 0:
                break
            items.append(_bound(v, depth + 1, budget))
        if len(items) < n:
            budget.cut = True
            items.append(f"…(+{n - len(items)} items)")
        return items
    return _cut_str(str(obj), budget)


def bound_record(data: Any) -> tuple[dict[str, Any], bool]:
    """``data`` cut to the limits above (a non-dict is wrapped as ``{"value": ...}``) and
    whether anything was cut. Never mutates ``data``."""
    budget = _Budget()
    out = _bound(data if isinstance(data, dict) else {"value": data}, 0, budget)
    if budget.cut:
        out["_truncated"] = True
    return out, budget.cut


def record_text(data: dict[str, Any]) -> str:
    """The JSON text stored for ``data``: at most ``MAX_BYTES`` (a summary beyond)."""
    text = dumps(data)
    if len(text) <= MAX_BYTES:
        return text
    return dumps({"_truncated": True, "bytes": len(text), "head": text[: MAX_BYTES // 2]})


def collapse_key(kind: str, data: dict[str, Any]) -> str:
    """What two records must share to count as one event repeated."""
    return kind + "\x00" + dumps({k: v for k, v in sorted(data.items()) if k not in VOLATILE})
