# lqrrepro: setup, tests, and the reproduction itself.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
TORCH_PIN := torch==2.13.0   # the CPU build; a bare "torch" would pull a multi-GB CUDA build

.PHONY: setup test test-all lint bench clean

$(BIN)/lqrrepro: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q "$(TORCH_PIN)"
	$(BIN)/pip install -q -e ".[dev,postgres]"
	touch $(BIN)/lqrrepro

setup: $(BIN)/lqrrepro

test: setup
	$(BIN)/python -m pytest -q

test-all: setup
	$(BIN)/python -m pytest -q -m ""

lint: setup
	$(BIN)/ruff check lqrrepro tests bench
	$(BIN)/ruff format --check lqrrepro tests bench

clean:
	rm -rf $(VENV) build *.egg-info
