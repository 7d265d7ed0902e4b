# Everything a fresh machine with Python 3.11 and git needs: `make repro` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

export DVC_NO_ANALYTICS := 1
export MLFLOW_DISABLE_TELEMETRY := true
export PYTHONHASHSEED := 0

.PHONY: install repro test ui bench mutation clean-venv

install: $(STAMP)

# Reinstall whenever the declared dependencies change.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

# --keep-going: a campaign that cannot be read fails its own stages (loudly, non-zero exit) while every other
# campaign's stages still run; only the stages that combine it are skipped.
repro: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/dvc repro --keep-going

test: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pytest -q -n 2 --dist loadfile

ui: $(STAMP)
	$(BIN)/mlflow ui --backend-store-uri "sqlite:///$(CURDIR)/mlflow.db" --host 127.0.0.1 --port 5000 --workers 1

bench: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m bench

# Mutation score of the data-core modules -> reports/metrics/mutation.json (a benchmark, not part of `make test`;
# tens of minutes on two cores). `make mutation MODULES="ledger fusion"` runs a subset and merges it in.
mutation: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" nice -n 15 $(BIN)/python -m bench.mutation $(MODULES)

clean-venv:
	rm -rf $(VENV)
