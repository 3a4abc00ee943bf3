# make demo / make test create .venv/ and (re)install the project when it is missing or stale.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1
export MAVLINK20 := 1

.PHONY: demo test test-under-load lint bench clean venv

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[test]'
	# MAVProxy for the interop tests, without its ~1.5 GB of GUI dependencies (headless use only)
	$(VPY) -m pip install --quiet --no-deps 'mavproxy>=1.8'
	# numba's kernels compiled once here, not by every process the tests start in a fresh clone
	$(VPY) -m mission.precompile
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VPY) -m mission demo

# Two pytest workers (pytest-xdist), one per core, a test file each at a time (module fixtures run once): most
# tests wait on processes and sockets, so the suite takes about half the serial time and every test runs beside
# another one, as under load (no test asserts a wall-clock duration).
PYTEST_WORKERS ?= 2
test: $(STAMP)
	$(VPY) -m ruff check .
	$(VPY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile

# The suite while LOAD_PROCS busy loops compete for the cores (2 on the development machine); the trap stops them
# however pytest ends.
LOAD_PROCS ?= 2
test-under-load: $(STAMP)
	$(VPY) -m ruff check .
	@set -e; pids=""; trap 'kill $$pids 2>/dev/null || true' EXIT INT TERM; \
	for i in $$(seq $(LOAD_PROCS)); do $(VPY) -c 'while True: pass' & pids="$$pids $$!"; done; \
	echo "test-under-load: busy loops$$pids"; \
	$(VPY) -m pytest -q

lint: $(STAMP)
	$(VPY) -m ruff check .

bench: $(STAMP)
	$(VPY) bench/bench_sim.py
	$(VPY) bench/bench_sitl.py
	$(VPY) bench/bench_companion.py

clean:
	rm -rf $(VENV) build *.egg-info
