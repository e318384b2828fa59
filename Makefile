# gaitware: make all | make test | make bench | make report | make fuzz
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RAW     ?= raw
DERIVED ?= derived
REPORTS ?= reports
REFERENCE ?= everyone
# EXPORT=no: make all without the OpenSim export
EXPORT  ?= opensim

.PHONY: all test bench report fuzz install clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

all: $(STAMP)
	$(BIN)/gaitware all --raw $(RAW) --derived $(DERIVED) $(if $(filter no,$(EXPORT)),--no-export)
	$(BIN)/gaitware report --derived $(DERIVED) --out $(REPORTS) --reference "$(REFERENCE)"

test: $(STAMP)
	$(BIN)/ruff check pipeline tests bench
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet "opensim>=4.5,<5"
	$(BIN)/python bench/run.py

fuzz: $(STAMP)
	GAITWARE_FUZZ_EXAMPLES=$${FUZZ_EXAMPLES:-500} $(BIN)/python -m pytest -q tests/test_production.py -k mutated

report: $(STAMP)
	$(BIN)/gaitware report --derived $(DERIVED) --out $(REPORTS) --reference "$(REFERENCE)"

clean:
	rm -rf $(VENV) $(DERIVED)/tables $(DERIVED)/state $(DERIVED)/gait.duckdb $(DERIVED)/opensim
