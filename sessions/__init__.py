"""exotutor sessions: persistence of sessions and their reports (built by a later issue)."""
