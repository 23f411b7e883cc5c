"""exotutor backend: FastAPI REST + WebSocket telemetry and the 3D view (built by a later issue)."""
