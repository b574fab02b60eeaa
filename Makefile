# ara-jax: every target creates .venv and installs what it needs, so a fresh clone needs nothing else.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP_TEST := $(VENV)/.installed-test
STAMP_RUN := $(VENV)/.installed-run
STAMP_BENCH := $(VENV)/.installed-bench
STAMP_DOCS := $(VENV)/.installed-docs
PYTEST_ARGS ?=
# pytest-xdist workers: one per core, at most 4 (each holds its compiled programs, ~3 GB).
JOBS ?= $(shell n=$$(nproc 2>/dev/null || echo 2); [ $$n -gt 4 ] && n=4; echo $$n)

.PHONY: demo test extended check lint format bench slow docs clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP_RUN): pyproject.toml constraints.txt | $(VENV)/bin/python
	$(PY) -m pip install -q -c constraints.txt -e ".[es]"
	touch $@

$(STAMP_TEST): pyproject.toml constraints.txt | $(VENV)/bin/python
	$(PY) -m pip install -q -c constraints.txt -e ".[test,es]"
	touch $@ $(STAMP_RUN) $(STAMP_DOCS)

$(STAMP_DOCS): pyproject.toml constraints.txt | $(VENV)/bin/python
	$(PY) -m pip install -q -c constraints.txt -e ".[docs]"
	touch $@

$(STAMP_BENCH): pyproject.toml constraints.txt | $(VENV)/bin/python
	$(PY) -m pip install -q -c constraints.txt -e ".[test,es,bench]"
	touch $@ $(STAMP_RUN) $(STAMP_TEST)

demo: $(STAMP_RUN)
	$(VENV)/bin/ara-jax demo --out out

lint: $(STAMP_TEST)
	$(VENV)/bin/ruff check ara_jax tests experiments benchmarks
	$(VENV)/bin/ruff format --check ara_jax tests experiments benchmarks

format: $(STAMP_TEST)
	$(VENV)/bin/ruff format ara_jax tests experiments benchmarks
	$(VENV)/bin/ruff check --fix ara_jax tests experiments benchmarks

# The suite in two tiers: make test runs every test but the second tier's (marked extended:
# about 20 s or more each on a cold cache, the end-to-end command runs, the tuning runs, the
# gradients of whole loops) and make extended runs those; CI (.ci/run) runs both, in that order.
test: lint
	$(PY) -m pytest -q -n $(JOBS) --dist loadgroup -m "not slow and not extended" $(PYTEST_ARGS)

extended: $(STAMP_TEST)
	$(PY) -m pytest -q -n $(JOBS) --dist loadgroup -m "extended and not slow" $(PYTEST_ARGS)

# The inner loop: lint and the fast subset (tests marked check), under 2 minutes.
check: lint
	$(PY) -m pytest -q -m "check and not slow" $(PYTEST_ARGS)

slow: $(STAMP_TEST)
	$(PY) -m pytest -q -n $(JOBS) --dist loadgroup -m slow $(PYTEST_ARGS)

# The three-way throughput table (docs/benchmarks.md): the sweep, NumPy, Numba; then the whole
# robot against MuJoCo and its work-precision diagram (docs/free_flight.md §8; MuJoCo is in the
# test extras).
bench: $(STAMP_BENCH)
	$(PY) benchmarks/run.py
	$(PY) benchmarks/free_flight.py --batch 512 --steps 2000 --repeat 3 --no-mjx
	$(PY) benchmarks/work_precision.py

# The documentation site, offline, into site/ (open site/index.html): docs/ and the API from the
# docstrings; --strict turns a broken link or a missing reference into a failure.
docs: $(STAMP_DOCS)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) out site .pytest_cache .ruff_cache
