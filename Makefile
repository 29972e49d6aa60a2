# The two commands of the README, each doing its own set-up on a fresh machine: the environment
# (VENV, default .venv) is made from pyproject.toml and constraints.txt when missing or older
# than them. CI (.ci/run) and the nightly workflow call these targets.
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin
# Exact suites (compared at their one tier, smoke), then learned suites with a committed
# results/reference/SUITE-TIER at 10 report seeds (issue 22 commits them; pushbox-v1's nightly
# tier takes about 6 h on 2 cores).
EXACT_SUITES ?= gridrooms
SUITES ?= pushbox-v1
TIER ?= nightly

.PHONY: env run test lint nightly paper tex

$(VENV)/.installed: pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -e ".[dev,ray]" -c constraints.txt
	touch $@

env: $(VENV)/.installed

run: env  # the main job on its small default: the exact grid rooms, about 20 s
	$(BIN)/btbench run gridrooms && $(BIN)/btbench report results/runs/gridrooms

lint: env
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint  # the default test run on every CPU (pytest-xdist, one test file per worker)
	$(BIN)/python -m pytest -n auto --dist loadfile --no-loadscope-reorder

nightly: env  # run, report and compare each suite against results/reference/SUITE-TIER
	$(BIN)/btbench nightly $(EXACT_SUITES) --tier smoke
	$(if $(strip $(SUITES)),$(BIN)/btbench nightly $(SUITES) --tier $(TIER))

paper: env  # paper/ from the committed references; main.pdf too where latexmk is installed
	$(BIN)/btbench paper --out paper $(if $(shell command -v latexmk),--pdf)

tex:  # the TeX packages the paper's build test needs (Debian; run as root)
	apt-get install -y --no-install-recommends $$(cat .ci/tex-packages)
