"""Fixtures of the runtime tests: leak checks, a fresh virtual CAN channel, fast settings."""

from tests.can_fixtures import channel, no_leaks, settings, setup, thread_errors  # noqa: F401  (fixtures)
