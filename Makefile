# Everything a fresh machine with Python 3.11 and git needs: `make repro` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

export DVC_NO_ANALYTICS := 1
export MLFLOW_DISABLE_TELEMETRY := true
export PYTHONHASHSEED := 0

.PHONY: install lock repro test ui ui-check bench mcu corpus mutation clean-venv

install: $(STAMP)

# Reinstall whenever the declared dependencies or their locked versions change. constraints.txt pins every
# package to the release the committed results were made with (docs/development.md).
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

# Re-resolve constraints.txt from pyproject.toml alone, in a scratch venv (then `make install`, `make repro`, and
# commit the new constraints.txt with dvc.lock and reports/: other releases may round differently).
lock:
	rm -rf .venv-lock && $(PYTHON) -m venv .venv-lock
	.venv-lock/bin/pip install --quiet --upgrade pip
	.venv-lock/bin/pip install --quiet -e '.[dev]'
	{ sed '/^[^#]/,$$d' constraints.txt; .venv-lock/bin/pip freeze --exclude-editable | sed -E 's/^([^=]+==[^+]+)\+.*$$/\1/'; } > constraints.txt.tmp
	mv constraints.txt.tmp constraints.txt && rm -rf .venv-lock

# --keep-going: a campaign that cannot be read fails its own stages (loudly, non-zero exit) while every other
# campaign's stages still run; only the stages that combine it are skipped.
repro: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/dvc repro --keep-going

test: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder --durations=15

# The project's store (HAARN_MLFLOW_URI overrides it): `haarn ui` resolves it like the stages do.
UI_PORT ?= 5000
ui: $(STAMP)
	$(BIN)/haarn ui --port $(UI_PORT)

# Headless-browser check of the MLflow UI: by-altitude table and altitude chart, screenshots in
# reports/figures/ui/. Installs Debian's chromium (apt-get, as root) when missing; skips with the reason if it cannot.
ui-check: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pipeline.ui_check

bench: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m bench

# Cross-compile models/haarn_int8 for Cortex-M7/M4, run the whole test split in QEMU bit-exact against the numpy
# reference, count instructions: reports/metrics/mcu.json (committed; not a DVC stage, docs/model.md).
mcu: $(STAMP)
	mcu/install_toolchain.sh
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pipeline.deploy.mcu

# Every real file of ../shared/data/real (or, without it, tests/data/real) through campaign add, check and the
# ingest..label stages in a scratch repository: reports/metrics/campaigns.json (committed; not a DVC stage).
corpus: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pipeline.real_corpus

# Mutation score of the data-core modules -> reports/metrics/mutation.json (a benchmark, not part of `make test`;
# tens of minutes on two cores). `make mutation MODULES="ledger fusion"` runs a subset and merges it in;
# MUTATION_ARGS="--workdir DIR --max-seconds S [--resume]" runs a long module in sittings (docs/development.md).
mutation: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" nice -n 15 $(BIN)/python -m bench.mutation $(MODULES) $(MUTATION_ARGS)

clean-venv:
	rm -rf $(VENV)
