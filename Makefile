# hopperflow: `make run` reproduces the paper at a reduced scale, `make test` runs every check. Both set up what they
# need first (a virtual environment with the Python dependencies and the extension built in
# release mode); stamp files inside the environment make re-runs skip finished steps.
#
#   make setup   create $(VENV) if missing, install the Python deps (and the readers ovito, vtk),
#                build the extension; as root with apt-get, the Debian packages $(SYS_DEPS)
#   make run     `hopperflow reproduce`: the paper's study at a reduced scale (about 10 min on
#                2 cores) into runs/reproduce/ (figures, CSV, report.md, report.html); continues an
#                interrupted one, skips finished runs
#   make test    cargo fmt --check, clippy -D warnings, cargo test, ruff, pytest
#   make bench   criterion kernels, cost per grain-step against N, hopperflow against LAMMPS
#                on the shared hopper (ends with the ratio line; BENCH_STEPS, BENCH_REPEATS)
#   make clean   remove the stamps and the built extension (keeps $(VENV) and target/)
#
# VENV=/some/where make test   uses (and creates) another environment.

VENV    ?= .venv
PYTHON  ?= python3.11
PY_DEPS ?= numpy scipy matplotlib h5py tqdm pyevtk lammps mpich hypothesis ruff pytest maturin
# The real readers of the snapshot formats (tests/test_readers.py; OVITO also renders the tracer
# figure of `make run`), with a stamp of their own so that adding them rebuilds nothing.
PY_READERS ?= ovito vtk
# Debian packages, installed as root where apt-get exists: headless Chromium for the report.html
# test; the Vulkan loader and driver that OVITO 3.17 loads at import (its Tachyon renderer draws
# the tracer figure without a display).
# OVITO's wheel also links these (ldd of its libraries, on Debian 12); most come with chromium.
SYS_DEPS ?= chromium fonts-dejavu-core libvulkan1 mesa-vulkan-drivers \
            libegl1 libgl1 libopengl0 libglx0 libfontconfig1 libglib2.0-0 libxkbcommon0 \
            libxcb-image0 libxcb-render-util0 libxcb-util1 libxcb-xkb1

# The MPI build (`cargo build --features mpi`: rsmpi over the system's MPICH) needs MPICH's
# headers, compiler wrapper and launcher, and libclang for the bindings. Debian's, not the
# venv's mpich wheel (LAMMPS'): the MPI programs are built with /usr/bin/mpicc and run with
# MPIRUN, the launcher of the same MPICH. MPI_ENV is expanded where a recipe uses it (`=`, not
# `:=`): on a fresh machine the $(MPI_OK) step installs MPICH after make has read this file, and
# read before that the wrapper would be the venv's mpicc, whose libmpi.so.12 loads only with the
# venv's lib/ on LD_LIBRARY_PATH.
MPI_DEPS ?= libmpich-dev mpich libclang-dev
MPIRUN   ?= $(shell command -v mpirun.mpich 2>/dev/null || echo mpirun)
MPI_ENV   = MPICC=$(shell command -v mpicc.mpich 2>/dev/null || echo mpicc) HOPPERFLOW_MPIRUN=$(MPIRUN)

VENV_ABS  := $(abspath $(VENV))
VPY       := $(VENV_ABS)/bin/python
DEPS_OK   := $(VENV_ABS)/.hopperflow-deps.stamp
EXT_OK    := $(VENV_ABS)/.hopperflow-ext.stamp
SYS_OK    := $(VENV_ABS)/.hopperflow-sys.stamp
READERS_OK := $(VENV_ABS)/.hopperflow-readers.stamp
MPI_OK    := $(VENV_ABS)/.hopperflow-mpi.stamp
RUST_SRC  := $(shell find crates -path '*/src/*.rs' 2>/dev/null) \
             Cargo.toml Cargo.lock $(wildcard crates/*/Cargo.toml)

# Build scripts of pyo3 and the tests read these; one interpreter for all cargo commands
# avoids rebuilding pyo3 when maturin and cargo would otherwise pick different ones.
export PYO3_PYTHON := $(VPY)
# LAMMPS' Python module needs MPICH's libmpi.so.12, which the mpich wheel puts in $(VENV)/lib.
TEST_ENV := LD_LIBRARY_PATH="$(VENV_ABS)/lib$${LD_LIBRARY_PATH:+:$$LD_LIBRARY_PATH}" MPLBACKEND=Agg

# clippy::neg_cmp_op_on_partial_ord flags `!(a > b)`, which numeric code uses on purpose to
# reject NaN; the engine does (crates/dem/src/walls.rs).
CLIPPY_ALLOW :=

.PHONY: all setup run test bench clean check-rust check-mpi check-python

all: test

$(VPY):
	$(PYTHON) -m venv $(VENV_ABS)

$(DEPS_OK): pyproject.toml | $(VPY)
	$(VPY) -m pip install --quiet --disable-pip-version-check $(PY_DEPS)
	touch $@

# With MPI installed ($(MPI_OK)), the extension has the cargo feature `mpi`
# (`Simulation.split_across_processes`, `mpirun.mpich -np N hopperflow run ...`).
$(EXT_OK): $(DEPS_OK) $(RUST_SRC) pyproject.toml | $(MPI_OK)
	if [ -f $(MPI_OK) ]; then feat="--features mpi"; else feat=""; fi; \
	$(MPI_ENV) VIRTUAL_ENV=$(VENV_ABS) PATH="$(VENV_ABS)/bin:$$PATH" $(VENV_ABS)/bin/maturin develop --release --quiet $$feat
	touch $@

$(READERS_OK): | $(VPY)
	$(VPY) -m pip install --quiet --disable-pip-version-check $(PY_READERS)
	touch $@

# Not root, or no apt-get: a message, no stamp (tried again next time); the tests that need these
# then skip, each saying why.
$(SYS_OK): | $(VPY)
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(SYS_DEPS) \
	  && touch $@; \
	else \
	  echo "make setup: not root or no apt-get: the Debian packages $(SYS_DEPS) are not installed"; \
	  echo "  (install them to run the report.html browser test and OVITO's rendering)"; \
	fi

# MPI for `--features mpi`: installed as root with apt-get; else a message (the MPI tests then
# skip, saying so).
$(MPI_OK): | $(VPY)
	@if command -v mpicc >/dev/null 2>&1 && command -v mpirun >/dev/null 2>&1 \
	    && ldconfig -p | grep -q libclang; then \
	  touch $@; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(MPI_DEPS) \
	  && touch $@; \
	else \
	  echo "make setup: not root or no apt-get: MPI is not installed; to build and test"; \
	  echo "  the MPI decomposition (cargo --features mpi) install an MPI with its compiler"; \
	  echo "  wrapper and launcher, and libclang (Debian: $(MPI_DEPS))"; \
	fi

setup: $(EXT_OK) $(READERS_OK) $(SYS_OK) $(MPI_OK)


run: setup
	$(TEST_ENV) $(VENV_ABS)/bin/hopperflow reproduce --out runs/reproduce

check-rust: setup
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings $(CLIPPY_ALLOW)
	cargo test --workspace --release --exclude hopperflow-py
	# Again with the CPU path fixed by the override variables (the default times every path
	# the CPU has; tests/determinism.rs also runs each path in turn), so that the variables'
	# narrowing is tested too.
	HOPPERFLOW_NO_AVX512=1 cargo test --release -p hopperflow-dem --test determinism --test wall_contacts
	HOPPERFLOW_AVX512=1 cargo test --release -p hopperflow-dem --test determinism --test wall_contacts

# The MPI build: clippy, and the rank-count test (the slabs example under $(MPIRUN) -np 2
# and -np 3 against one process), where MPI is installed.
check-mpi: setup
	@if [ -f $(MPI_OK) ]; then \
	  $(MPI_ENV) cargo clippy -p hopperflow-dem --features mpi --all-targets -- -D warnings $(CLIPPY_ALLOW) && \
	  $(MPI_ENV) cargo clippy -p hopperflow-py --features mpi --all-targets -- -D warnings $(CLIPPY_ALLOW) && \
	  $(MPI_ENV) cargo build --release -p hopperflow-dem --features mpi --example slabs && \
	  $(MPI_ENV) cargo test --release -p hopperflow-dem --features mpi --test mpi_ranks -- --nocapture --test-threads=1; \
	else \
	  echo "check-mpi: skipped: MPI is not installed (see make setup)"; \
	fi

check-python: setup
	$(VENV_ABS)/bin/ruff check python tests fuzz bench validation
	$(TEST_ENV) $(VPY) -m pytest -q tests

test: check-rust check-mpi check-python

bench: setup
	@if [ -f $(MPI_OK) ]; then $(MPI_ENV) cargo build --release -p hopperflow-dem --features mpi --example slabs; fi
	cargo bench -p hopperflow-dem --bench kernels
	$(TEST_ENV) $(VPY) bench/scaling.py --max-n $${BENCH_MAX_N:-1000000}
	$(TEST_ENV) $(VPY) bench/compare_lammps.py --steps $${BENCH_STEPS:-5000} --repeats $${BENCH_REPEATS:-2}

clean:
	rm -f $(DEPS_OK) $(EXT_OK) python/hopperflow/_core*.so
