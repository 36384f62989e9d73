# Set-up is automatic: every target bootstraps .venv idempotently.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= demo_out

.PHONY: demo test test-all bench bench-paper bench-paper-quick lint format clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# The CPU build of torch first: a looser requirement would pull a multi-GB CUDA build.
	$(BIN)/python -m pip install -q --no-compile torch==2.13.0
	$(BIN)/python -m pip install -q --no-compile -e '.[dev,ray,viewer,tensorboard]'
	# Byte-compile what pip installed, on every core: pip compiles file by file on one, and did
	# so for 62 of the 100 s of this set-up on 2 cores (docs/results/timings/install_050eec2.txt). Like pip,
	# this skips the few files written in a newer Python's syntax.
	$(BIN)/python -c "import compileall, sysconfig; [compileall.compile_dir(d, quiet=2, workers=0) for d in {sysconfig.get_path('purelib'), sysconfig.get_path('platlib')}]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/cpuav demo --out $(OUT)

# Two pytest workers, a test file each at a time (its module fixtures set up once): 226 s
# against 302 s in one process on 2 idle cores (docs/benchmark.md, "Test suite and demo").
PYTEST := $(BIN)/python -m pytest -q -n 2 --dist loadfile

test: $(STAMP)
	$(PYTEST)

test-all: $(STAMP)
	$(PYTEST) -m ''

bench: $(STAMP)
	$(BIN)/python benchmarks/render.py
	$(BIN)/python benchmarks/generate.py
	$(BIN)/python benchmarks/scale.py
	$(BIN)/python benchmarks/profile_flight.py --preset small --top 15
	$(BIN)/python benchmarks/model_speed.py

# The paper's performance–bandwidth benchmark (docs/benchmark.md gives its measured time on 2 cores;
# bench-paper-quick: every step, small). Results go to docs/results/paper, the data to bench_paper.
bench-paper: $(STAMP)
	$(BIN)/python -m benchmarks.paper_benchmark --out bench_paper --results docs/results/paper

bench-paper-quick: $(STAMP)
	$(BIN)/python -m benchmarks.paper_benchmark --out bench_paper_quick --size quick

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) $(OUT) bench_paper bench_paper_quick bench_curve build *.egg-info
