# One entry point per job a newcomer would guess. Every target installs first if needed.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?= -n 2

.PHONY: install test pytest lint type format docs bench train clean

$(STAMP): setup.cfg pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU build of torch first: an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[tests,docs,plots,bench]"
	touch $(STAMP)

install: $(STAMP)

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

type: install
	$(VENV)/bin/mypy

# pytest exits 5 when it collected no test: that is a failure here too (any non-zero status stops make).
pytest: install
	$(PY) -m pytest $(PYTEST_ARGS)

test: lint type pytest

format: install
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

docs: install
	$(PY) -m docs.gen_tables
	$(VENV)/bin/mkdocs build --strict

bench: install
	$(PY) -m benchmarks.run_all

train: install
	$(VENV)/bin/sb3-iobc train

clean:
	rm -rf site build *.egg-info .pytest_cache .mypy_cache .ruff_cache
