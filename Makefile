# Two entry points for a fresh machine with Python >= 3.11: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench lint typecheck clean study-check faults grid bedside docs-tables crash-soak loop-check estop-soak never-worse course long-session

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/exotutor serve --demo

# The browser tests drive Debian's Chromium (Playwright cannot download its own here).
CHROMIUM := /usr/bin/chromium
$(CHROMIUM):
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing Debian's chromium for the browser tests"; \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1 || \
	  { apt-get update -qq >/dev/null 2>&1 && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1; } || \
	  echo "chromium could not be installed: the browser tests will be skipped"; \
	else echo "no $(CHROMIUM) (installing it needs root and apt): the browser tests will be skipped"; fi

# The suite: lint, format, types, then the tests (CI runs exactly this).
test: $(STAMP) $(CHROMIUM)
	$(BIN)/ruff check controller backend sessions tests benchmarks
	$(BIN)/ruff format --check controller backend sessions tests benchmarks
	$(BIN)/mypy controller sessions backend
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python -m benchmarks

# The loop's acceptance runs against the machine's floor (10 x 200 Hz and 5 x 1 kHz of 20 s,
# one 200 Hz run with 20 live changes of each kind; about 16 min): one table, exit 1 on a fail.
loop-check: $(STAMP)
	$(BIN)/python -m benchmarks.loop_check

# The 200-run sampled cohort study, locally and on a Dask LocalCluster: identical rows.
study-check: $(STAMP)
	$(BIN)/python -m pytest -m study tests/sim/test_cohort.py -q -s

# The adaptive controllers' (mpc, optimal) assist-as-needed properties over the whole grid (432
# points, 2592 trials, two worker processes). The suite runs a sample.
grid: $(STAMP)
	$(BIN)/python -m pytest -m study tests/control/test_assist_as_needed.py -q -s

# Never worse than no robot: E_RMS of mpc and optimal at the defaults against transparent, every
# preset and participation, seeds 1-5 (90 sessions, about 1 min); exit 1 where one is worse.
never-worse: $(STAMP)
	$(BIN)/python -m benchmarks.never_worse

# A simulated course of therapy (recovering, regressing, stable) over five seeds; the suite runs two.
course: $(STAMP)
	EXOTUTOR_COURSE_SEEDS=1,2,3,4,5 $(BIN)/python -m pytest tests/sessions/test_course.py -q

# The fault tests with the issue's 50 start/e-stop races (the suite runs a sample of 3).
faults: $(STAMP)
	EXOTUTOR_FAULT_RACES=50 $(BIN)/python -m pytest tests/faults -q

# The server SIGKILLed at random moments of 20 sessions: stored frames = ticks run, each session
# (the suite kills it in 3).
crash-soak: $(STAMP)
	EXOTUTOR_CRASH_SOAK=20 $(BIN)/python -m pytest tests/backend/test_server_crash.py -q -s

# A 1 kHz session of 10 min on the CAN emulator through the real server, the dashboard open in
# Chromium as its controlling screen; its misses beside the floor's (exit 1 unless it ends ok).
long-session: $(STAMP) $(CHROMIUM)
	$(BIN)/python -m benchmarks.long_session

# The e-stop soak: 1000 presses at random moments of a session's life, from REST, the socket,
# the button's datagram and the listener's own door, each checked at the loop's torque and on
# a watching browser page (the suite runs 30).
estop-soak: $(STAMP) $(CHROMIUM)
	EXOTUTOR_ESTOP_PRESSES=1000 $(BIN)/python -m pytest tests/faults/test_estop_soak.py -q

# The bedside browser tests with the issue's 60 s of healthy walking (the suite walks 30 s).
bedside: $(STAMP) $(CHROMIUM)
	EXOTUTOR_BROWSER_WALK_S=60 $(BIN)/python -m pytest tests/frontend/test_bedside_browser.py -q -s

# Every table of numbers in docs/ that comes from running the code, regenerated from a fresh run
# (tests/test_doc_tables.py checks them; the grid's table alone takes about 4 min on 2 cores).
docs-tables: $(STAMP)
	$(BIN)/python -m tests.doctables --write

lint: $(STAMP)
	$(BIN)/ruff check controller backend sessions tests benchmarks
	$(BIN)/ruff format --check controller backend sessions tests benchmarks
	$(MAKE) typecheck

typecheck: $(STAMP)
	$(BIN)/mypy controller sessions backend

clean:
	rm -rf $(VENV) build *.egg-info
