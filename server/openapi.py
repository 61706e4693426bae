"""The OpenAPI document as the running cell defines it.

FastAPI builds the document from the schemas (``server.schemas``); what only the live twin knows
is filled in here, once it is up: every ``hole`` field's maximum is the model's last hole index
(``n_holes - 1``, from the twin at start-up), so that the document and the twin's own check
(``sim.twin.Twin._check_hole``) agree. Built once, after start-up, then cached.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi


def bound_holes(node: Any, n_holes: int) -> None:
    """Set ``maximum = n_holes - 1`` on every integer schema of a ``hole`` property (in place)."""
    if isinstance(node, dict):
        props = node.get("properties")
        if isinstance(props, dict) and isinstance(props.get("hole"), dict):
            hole = props["hole"]
            for part in [hole, *hole.get("anyOf", [])]:
                if part.get("type") == "integer":
                    part["maximum"] = n_holes - 1
        for v in node.values():
            bound_holes(v, n_holes)
    elif isinstance(node, list):
        for v in node:
            bound_holes(v, n_holes)


def install_openapi(app: FastAPI) -> None:
    """Replace ``app.openapi`` with the builder above."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        doc = get_openapi(
            title=app.title,
            version=app.version,
            description=app.description,
            routes=app.routes,
        )
        n_holes = getattr(app.state, "n_holes", None)
        if isinstance(n_holes, int) and n_holes > 0:
            bound_holes(doc, n_holes)
            app.openapi_schema = doc  # complete: cache it
        return doc

    app.openapi = openapi  # type: ignore[method-assign]
