# footpath: every target installs what it needs into .venv from nothing.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup test check test-slow lint bench clean view certs up down

setup: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) on PATH"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,bench]'
	@# Graphviz renders `footpath graph --png`; as root, install it from the system's packages.
	@command -v dot >/dev/null || { [ "$$(id -u)" = 0 ] && \
		{ apt-get install -y -qq graphviz >/dev/null 2>&1 || \
		  { apt-get update -qq && apt-get install -y -qq graphviz >/dev/null; }; } || \
		echo "note: install graphviz for 'footpath graph --png'"; }
	$(PY) -m services.warmup  # compile the JIT kernels into numba's cache once
	touch $(STAMP)

# The whole suite, as CI runs it; the slowest tests are listed at the end.
test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider --durations=25

# The edit-test loop: lint, then every test not marked slow (no whole-stack system tests).
check: lint
	$(PY) -m pytest -q -p no:cacheprovider -m "not slow" -x

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

# Run the stack (deploy/stack.toml) on the office world and walk to its default goal; Ctrl-C stops.
up: $(STAMP)
	$(PY) -m services.stack up $(if $(WORLD),--world $(WORLD))

# Stop a stack started with `make up` (e.g. in the background or another shell).
down: $(STAMP)
	$(PY) -m services.stack down

bench: $(STAMP)
	$(PY) -m tests.bench $(ROOMS)

# Open the newest .rrd under runs/ in Rerun. Headless, serve it to a browser on loopback
# (services/viz/serve.py): the viewer page on port 9090 loads the file from port 9877 over
# HTTP, with no gRPC server (which would keep a core busy); a remote user forwards both ports.
view: $(STAMP)
	@f=$$(ls -t runs/*.rrd runs/*/*.rrd 2>/dev/null | head -n 1); \
	if [ -z "$$f" ]; then \
		echo "no .rrd under runs/: record one with 'python -m services.viz' or convert a run with 'python -m services.viz.convert RUN.mcap'"; exit 1; \
	elif [ -n "$$DISPLAY$$WAYLAND_DISPLAY" ]; then \
		echo "opening $$f"; $(VENV)/bin/rerun "$$f"; \
	else \
		echo "no display here: serving $$f to a browser"; \
		$(PY) -m services.viz.serve "$$f"; \
	fi

# The browser test of the Rerun view (tests/system/test_viewer.py): a mission's .rrd served and
# screenshotted in headless Chromium (installed with apt-get when missing). Minutes on the
# software rasteriser, many more on a busy machine, so it is not part of `make test`.
# FOOTPATH_SAVE_SCREENSHOT=1 make test-slow stores the screenshot as docs/viewer.png.
test-slow: $(STAMP)
	FOOTPATH_BROWSER_TEST=1 $(PY) -m pytest -q -p no:cacheprovider tests/system/test_viewer.py

# Certificates of the security profile (deploy/secure): a CA and one certificate per role, in
# deploy/secure/certs/ (git-ignored). FORCE=1 remakes them.
certs:
	deploy/secure/make_certs.sh deploy/secure/certs

clean:
	rm -rf $(VENV) build *.egg-info
