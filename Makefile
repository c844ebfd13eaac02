# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench bench-all soak clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/balancer demo

test: $(STAMP)
	$(PY) -m pytest

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

# one table: loop cost, frame-to-command latency, decoder rate, lock-step speed, closed loop
bench: $(STAMP)
	nice -n 10 $(PY) benchmarks/bench.py

# every detailed benchmark (codec, link, loop, simulator physics, closed-loop targets)
bench-all: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# the daemon against the pty rig in real time with light faults; SOAK_S seconds (default 600)
SOAK_S ?= 600
soak: $(STAMP)
	SOAK_S=$(SOAK_S) $(PY) benchmarks/soak.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
