# The two commands of the README: `make demo` (set up, run the main job) and `make test`.
# `make results` regenerates every results file the README links, one after another (about 5 hours
# on the 2-core development machine, most of it the reconstruction table; each target can run alone).
PY ?= python
.PHONY: setup demo test lint benchmark results \
	results-benchmark results-baselines results-normals results-orientation results-reconstruction \
	results-real-scans results-lidar results-virtual-scans results-speed results-large-scans results-denoise-survey

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m pipelines.reconstruct --shape netsuke

lint: setup
	$(PY) -m ruff check .

test: lint
	$(PY) -m pytest -q

benchmark: setup
	$(PY) -m adafit.data.benchmark --split all

results: results-benchmark results-baselines results-normals results-orientation results-reconstruction \
	results-real-scans results-lidar results-virtual-scans results-speed results-large-scans results-denoise-survey

results-benchmark: setup        # results/benchmark.md
	$(PY) -m adafit.data.benchmark --split all --report results/benchmark.md

results-baselines: setup        # results/baselines.{md,json}: the classical methods' k, chosen on train
	$(PY) -m evaluation.baselines

results-normals: setup          # results/adafit.{md,json}: AdaFit against the classical bar, test and val
	$(PY) -m evaluation.adafit_table --splits test val --oracle-ks 16 32 64 128 256 512 1024 2048 \
		--models adafit-lite adafit-lite+smooth adafit-lite@512 adafit-lite+smooth@512 \
		research/runs/adafit-lite-density300-no-offsets/last.pt research/runs/adafit-lite-density300-no-csa/last.pt

results-orientation: setup      # results/orientation.md, results/orientation_med.md
	$(PY) -m evaluation.orientation
	$(PY) -m evaluation.orientation --noise med --name orientation_med

results-reconstruction: setup   # results/reconstruction_default.{md,json,png}: reconstruction and denoising
	$(PY) -m evaluation.reconstruction --workers 2 --sources adafit-lite --denoisers lu:adafit-lite --name reconstruction_default \
		--shapes netsuke liberty angle_block beetle fertility plate_holes

results-real-scans: setup       # results/real_scans.{md,json,png}
	$(PY) -m evaluation.real_scans

results-lidar: setup           # results/lidar.{md,json}: the survey files of <data root>/lidar
	$(PY) -m evaluation.lidar

results-virtual-scans: setup    # results/virtual_scans.{md,json}
	$(PY) -m evaluation.virtual_scans

results-speed: setup            # results/speed.md
	$(PY) benchmarks/speed.py --threads 2

results-large-scans: setup      # results/large_scans.md
	$(PY) benchmarks/large_scans.py

results-denoise-survey: setup   # results/denoise_survey.md (about 60 min on 2 cores)
	$(PY) benchmarks/denoise_survey.py --part block --points 1000000 --seeds 5 --noise 0.03 0.10
	$(PY) benchmarks/denoise_survey.py --part block --points 250000 --seeds 11 17 --noise 0.03 0.10
	$(PY) benchmarks/denoise_survey.py --part files
	$(PY) benchmarks/denoise_survey.py --part reconstruct --seeds 5 --noise 0.03 --reconstruct-points 200000
	$(PY) benchmarks/denoise_survey.py --part tiled --tiled-points 2000000 --seeds 5 --noise 0.03
	$(PY) benchmarks/denoise_survey.py --report
