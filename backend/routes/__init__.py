"""The REST API under ``/api``, one router per resource, each module its OpenAPI tag.

``auth`` logs in and out and hands out stream tickets; ``users`` is the admin's accounts;
``sites`` the sites users are members of and patients belong to; ``devices`` a site's
exoskeletons, their health and each one's own e-stop;
``patients`` the patients' records; ``next_session`` the plan for a patient's next
session (proposed, accepted or changed); ``sessions`` the sessions as records (create, list,
summary, notes, sign-off) and the catalogues one is created from (presets, controllers);
``live`` drives a running session (start … stop, weights, controller, suggestion, e-stop,
safety reset); ``reports`` a session's files (JSON, CSV, telemetry, PDFs, FHIR) and the
healthy reference; ``research`` the what-if replays; ``admin`` the audit log and the running
sessions; ``health`` whether the server is up and where the 3D view is. What they share (the
store, the manager, the caller's role) is :mod:`backend.deps`; the telemetry socket and the
3D view's proxy, which are not in the schema, are :mod:`backend.ws` and
:mod:`backend.viewer_proxy`.
"""

from __future__ import annotations

from fastapi import APIRouter

from backend.routes import (
    admin,
    auth,
    devices,
    health,
    live,
    next_session,
    patients,
    reports,
    research,
    sessions,
    sites,
    users,
)

ROUTERS: tuple[APIRouter, ...] = (
    auth.router,
    users.router,
    sites.router,
    devices.router,
    patients.router,
    next_session.router,
    sessions.router,
    live.router,
    reports.router,
    research.router,
    admin.router,
    health.router,
)
"""Every router of the API, in the order :func:`backend.app.create_app` includes them."""
