# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench robustness lint clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,lint]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/balancer demo

test: $(STAMP)
	$(PY) -m pytest

# ruff, configured in pyproject.toml ([tool.ruff]); .ci/run runs it too
lint: $(STAMP)
	$(VENV)/bin/ruff check .

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# the README's robustness table: the daemon on rigs that differ from its config (lock-step)
robustness: $(STAMP)
	nice -n 10 $(PY) benchmarks/bench_robustness.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
