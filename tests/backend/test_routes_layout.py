"""One router per resource: every operation of the schema has one tag, the tag names the
module of ``backend.routes`` its handler is written in, and each of those modules has routes."""

from __future__ import annotations

import importlib
from pathlib import Path

from fastapi.routing import APIRoute

from backend.app import create_app
from backend.settings import Settings

TAGS = (
    "auth",
    "users",
    "sites",
    "devices",
    "patients",
    "next_session",
    "sessions",
    "live",
    "reports",
    "research",
    "admin",
    "health",
)


def test_each_operation_is_tagged_with_the_module_of_its_handler(tmp_path: Path) -> None:
    schema = create_app(Settings(data_dir=tmp_path, secret_key="k" * 32)).openapi()
    tagged = {
        (method, path): op.get("tags", [])
        for path, ops in schema["paths"].items()
        for method, op in ops.items()
    }
    assert all(len(tags) == 1 and tags[0] in TAGS for tags in tagged.values()), tagged
    handled = {}
    for tag in TAGS:
        module = importlib.import_module(f"backend.routes.{tag}")
        routes = [r for r in module.router.routes if isinstance(r, APIRoute)]
        assert routes, f"backend.routes.{tag} has no routes"
        for route in routes:
            assert route.endpoint.__module__ == module.__name__, route.path
            handled.update({(m.lower(), route.path): [tag] for m in route.methods})
    assert handled == tagged  # every operation is one of these modules' routes, with its tag
