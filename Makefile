# anerf: `make demo` installs everything and runs the main job; `make test` installs and runs the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_OUT ?= out/demo

.PHONY: setup demo test bench

setup:
	bash scripts/setup.sh

demo: setup
	$(VENV)/bin/anerf demo --out $(DEMO_OUT)

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) bench/bench_render.py
	$(PY) bench/bench_prepare.py
