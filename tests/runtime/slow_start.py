"""A target whose module takes a minute to import where ``EXOTUTOR_TEST_SLOW_START`` is set:
a spawned child's heavy start-up (NumPy, numba, SQLAlchemy on a loaded machine), stretched so
that a test can kill the parent meanwhile (the parent imports it before setting the variable)."""

import os
import time

if os.environ.get("EXOTUTOR_TEST_SLOW_START"):
    time.sleep(60.0)


def target() -> None:
    """Never reached in the tests: the parent is killed while this module is imported."""
