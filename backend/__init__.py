"""exotutor backend: the FastAPI server (REST, WebSocket telemetry), the session manager and the 3D view."""
