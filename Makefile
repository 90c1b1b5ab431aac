# bulletform: every target installs into .venv first if needed.
PY      := .venv/bin/python
THREADS ?= 2
EXTRAS  ?= dev,pettingzoo,ray,ros,marl
comma   := ,
# one stamp per set of extras, so `make install EXTRAS=...` installs what it is asked for
STAMP   := .venv/.installed-$(subst $(comma),-,$(EXTRAS))

.PHONY: install test test-fast lint train train-default eval bench bench-quick clean

install: $(STAMP)

$(STAMP): pyproject.toml constraints-cpu.txt
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints-cpu.txt -e ".[$(EXTRAS)]"
	touch $(STAMP)

# pytest-xdist: one test process per core (THREADS); then the tests that start Ray, which
# spread over the cores themselves, in one process
test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider -n $(THREADS) -m "not ray" tests
	$(PY) -m pytest -q -p no:cacheprovider -m ray tests

# the unit tests: no simulator episode longer than a few seconds, no training, pools or Ray
test-fast: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider -n $(THREADS) -m "not slow" tests

# ruff, and mypy on bulletform/ (pyproject.toml [tool.mypy]: its baseline)
lint: $(STAMP)
	$(PY) -m ruff check bulletform tests bench experiments
	$(PY) -m ruff format --check bulletform tests bench experiments
	$(PY) -m mypy bulletform

train: $(STAMP)
	$(PY) -m bulletform train --config train/paper.toml --run-dir runs/paper-triangulation --resume-if-exists

# the default triangulation network's curriculum, seven stages in one run (3.70 h measured on the
# 2-core machine with one torch thread, beside evaluations; docs/experiments.md, "Shipped")
train-default: $(STAMP)
	$(PY) -m bulletform train --config train/triangulation.toml --run-dir runs/triangulation --resume-if-exists

eval: $(STAMP)
	$(PY) -m bulletform evaluate --config evaluate/default.toml --out reports/default

bench: $(STAMP)
	$(PY) -m bulletform bench --out bench/results.json

# every bench section in about two minutes (CI runs it): proves the bench runs on this install
bench-quick: $(STAMP)
	$(PY) -m bulletform bench --quick

clean:
	rm -rf .venv build *.egg-info
