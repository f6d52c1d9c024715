# Two commands on a fresh machine: `make demo` and `make test`. Both create
# .venv, install every dependency, build the Rust extension and install the
# package and its bundled plugins.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
export VIRTUAL_ENV := $(abspath $(VENV))
export PATH := $(abspath $(VENV))/bin:$(PATH)
export CARGO_TERM_COLOR := never

PLUGINS := $(wildcard plugins/*/pyproject.toml)
# pip's own progress on a terminal, quiet in CI logs.
PIP_PROGRESS := $(if $(CI),-q,)

# Headless OpenGL for MuJoCo's offscreen renderer (EGL, with OSMesa as fallback).
SYSTEM_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libosmesa6

.PHONY: install system-deps demo test test-rust test-python lint bench corpus corpus-perform corpus-compare fuzz-limits fuzz-parsers fuzz-smoke clean

system-deps:
	@missing=$$(for p in $(SYSTEM_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
		if [ "$$(id -u)" = 0 ]; then \
			echo "installing $$missing"; \
			apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
		else \
			echo "warning: missing $$missing (run: sudo apt-get install $$missing); rendering will fail"; \
		fi; \
	fi

$(VENV)/.deps: pyproject.toml $(PLUGINS)
	$(MAKE) system-deps
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	@# One dependency list: pyproject.toml's `dev` extra, expanded here so
	@# that the Rust extension is built once, below, without build isolation.
	$(PY) tools/extras.py dev > $(VENV)/requirements-dev.txt
	$(PIP) install $(PIP_PROGRESS) -r $(VENV)/requirements-dev.txt
	touch $@

install: $(VENV)/.deps
	@echo "building the Rust extension (the first build takes about 3 minutes)"
	$(PIP) install $(PIP_PROGRESS) --no-build-isolation --no-deps -e .
	@# numba compiles librosa's kernels on first import; do it once here, not in a test.
	$(PY) -c "import librosa.feature, librosa.onset, librosa.beat"
	$(if $(PLUGINS),$(PIP) install -q --no-build-isolation $(foreach p,$(PLUGINS),-e $(dir $(p))))

demo: install
	$(VENV)/bin/retempo demo

test: install lint test-rust test-python fuzz-smoke

test-rust:
	cargo test -p retempo-core --release

test-python:
	$(PY) -m pytest

lint: $(VENV)/.deps
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests benches plugins tools
	$(VENV)/bin/ruff format --check python tests benches plugins tools
	$(PY) -m mypy.stubtest retempo._core --allowlist stubtest-allowlist.txt

# 10^6 random scaling problems through the exact verifier and a 64x dense check.
fuzz-limits:
	RETEMPO_FUZZ_CASES=$${RETEMPO_FUZZ_CASES:-1000000} cargo test -p retempo-core --release \
		--test fuzz_limits -- --ignored --nocapture fuzz_limits_full

# Every take of ../shared/data on every bundled robot at five speeds, both beat sources.
CORPUS_OUT ?= out/corpus/corpus.csv
corpus: install
	$(VENV)/bin/retempo batch --data ../shared/data --robot hrp2 --robot jvrc1 \
		--robot ../shared/robots/hrp4c/HRP4Cmain.urdf \
		--speed 0.5 --speed 1.0 --speed 1.2 --speed 1.5 --speed 2.0 \
		--beats motion --beats 120bpm -o $(CORPUS_OUT)

# The live performer on every take and bundled robot: the take's own beats,
# and a +-20 % tempo ramp, against the offline result.
PERFORM_OUT ?= out/corpus/perform.csv
corpus-perform: install
	$(VENV)/bin/retempo batch --data ../shared/data --robot hrp2 --robot jvrc1 \
		--robot ../shared/robots/hrp4c/HRP4Cmain.urdf \
		--speed 1.0 --beats motion --perform -o $(PERFORM_OUT)

# Against the baselines (issue "keep the dance"): every take and bundled
# robot at 1.0-2.0x, detail, range of motion and plateaus of retempo and of
# the better of clip and Pollard.
COMPARE_OUT ?= out/corpus/compare.csv
corpus-compare: install
	$(VENV)/bin/retempo batch --data ../shared/data --robot hrp2 --robot jvrc1 \
		--robot ../shared/robots/hrp4c/HRP4Cmain.urdf \
		--speed 1.0 --speed 1.2 --speed 1.5 --speed 2.0 \
		--beats motion --beats 120bpm --compare -o $(COMPARE_OUT)

bench: install
	$(PY) benches/bench_bspline.py
	$(PY) benches/bench_mocap.py
	$(PY) benches/bench_scale.py
	$(PY) benches/bench_perform.py
	$(PY) benches/bench_corpus.py
	$(PY) benches/bench_robots.py

clean:
	rm -rf $(VENV) target

# Coverage-guided fuzzing of the mocap readers with cargo-fuzz (installed
# from crates.io when missing). cargo-fuzz needs nightly compiler flags; this
# machine's stable toolchain accepts them with RUSTC_BOOTSTRAP=1, so no
# nightly download is needed. FUZZ_SECONDS per target, or FUZZ_RUNS runs.
FUZZ_SECONDS ?= 60
FUZZ_RUNS ?=
FUZZ_LIMIT = $(if $(FUZZ_RUNS),-runs=$(FUZZ_RUNS),-max_total_time=$(FUZZ_SECONDS))
fuzz-parsers:
	@command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
	cd rust && for t in asf amc bvh; do \
		RUSTC_BOOTSTRAP=1 cargo fuzz run --fuzz-dir fuzz $$t -- $(FUZZ_LIMIT) -max_len=8192 || exit 1; \
	done

# The 60 s smoke run of `make test`: 20 s per reader.
fuzz-smoke:
	$(MAKE) fuzz-parsers FUZZ_SECONDS=20 FUZZ_RUNS=
