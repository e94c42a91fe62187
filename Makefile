# The two commands of the README: `make demo` (set up, run the main job) and `make test`.
PY ?= python
.PHONY: setup demo test benchmark

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m pipelines.reconstruct --shape netsuke

test: setup
	$(PY) -m pytest -q

benchmark: setup
	$(PY) -m adafit.data.benchmark --split all
