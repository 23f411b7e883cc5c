"""exotutor sessions: the store of every session, its telemetry and reports.

Modules, one job each:

* :mod:`sessions.db`: engines (SQLite default, any URL via ``EXOTUTOR_DATABASE_URL``),
  migrations, :func:`~sessions.db.open_database` (what an application calls at start);
* :mod:`sessions.models`: the tables; :mod:`sessions.state`: the session state machine;
* :mod:`sessions.repository`: users, patients, sessions, parameter changes, safety events,
  patient deletion with an audit record, crash recovery;
* :mod:`sessions.recorder`: telemetry from the 200 Hz loop without blocking it;
* :mod:`sessions.telemetry`, :mod:`sessions.stepmetrics`: chunks and per-step metrics;
* :mod:`sessions.simulation`: a whole simulated run into the store;
* :mod:`sessions.progress`: per-session means, trends, last vs previous;
* :mod:`sessions.reports`: PDF, CSV and JSON; :mod:`sessions.cli`: the commands.

``controller`` never imports this package.
"""
