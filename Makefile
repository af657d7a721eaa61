# Developer entry points. `make test` is all a fresh clone needs (CI runs exactly that).
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup test lint demo bench clean

setup:
	bash scripts/setup.sh

test: setup
	$(BIN)/ruff check .
	$(BIN)/pytest -q

lint: setup
	$(BIN)/ruff check .

demo: setup
	$(BIN)/iann-mppi demo

bench: setup
	$(BIN)/iann-mppi bench

clean:
	rm -rf $(VENV) build install log .pytest_cache .ruff_cache *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
