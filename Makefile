# muscle_fenics — two commands do everything on a fresh Debian bookworm machine:
#   make demo   run the shipped default scene, parallel fibers (results/demo/)
#   make test   install what is missing, lint, run the tests serially and on 2 MPI ranks
#
# The FEniCSx stack comes from Debian (DOLFINx 0.5.2, PETSc 3.18, numpy 1.24) and lives in the
# system interpreter; .venv sees it through --system-site-packages. pip installs only this
# project (editable, no dependencies) and ruff: it never touches Debian's numpy. OpenBLAS
# (serial: no threads to oversubscribe under MPI) replaces Debian's reference BLAS behind
# MUMPS and numpy through the alternatives system: the reference's LU factorisation is 3.9×
# faster with it (measured, docs/benchmarks.md "Solvers").

SHELL := /bin/bash
SYSPY := /usr/bin/python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-done
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
APT_PACKAGES := python3-dolfinx-real python3-petsc4py python3-ufl python3-gmsh python3-meshio python3-numba \
	python3-mpi4py python3-scipy python3-matplotlib python3-tqdm python3-pytest python3-pytest-xdist \
	python3-h5py python3-h5py-mpi python3-hypothesis python3-venv \
	python3-setuptools python3-wheel openmpi-bin
STACK_CHECK := import dolfinx, petsc4py, ufl, basix, gmsh, meshio, h5py, h5py._debian_h5py_mpi, numba, mpi4py, scipy, matplotlib, tqdm, pytest, xdist, hypothesis, setuptools
RUFF := ruff==0.8.4
EZC3D := ezc3d==1.7.2
MPIRUN := mpirun --allow-run-as-root --oversubscribe -n 2
DEMO_OUT := results/demo

.PHONY: setup demo test lint test-serial test-mpi bench opensim clean

setup: $(STAMP)

$(STAMP): pyproject.toml Makefile
	@if ! $(SYSPY) -c "$(STACK_CHECK)" 2>/dev/null || ! command -v mpirun >/dev/null; then \
		echo "== installing the Debian FEniCSx stack (apt-get)"; \
		$(SUDO) apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $(APT_PACKAGES); \
	fi
	@if ! ls /usr/lib/*/openblas-serial/libblas.so.3 >/dev/null 2>&1; then \
		echo "== installing OpenBLAS for MUMPS (apt-get)"; \
		( $(SUDO) apt-get update -qq && \
		  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq libopenblas0-serial ) \
		|| echo "== warning: OpenBLAS not installed: MUMPS runs on the reference BLAS" \
			"(factorisations about 4x slower; results unchanged)"; \
	fi
	@[ -x $(PY) ] || $(SYSPY) -m venv --system-site-packages $(VENV)
	@$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	@$(PY) -m pip install -q --no-deps $(RUFF) $(EZC3D)
	@$(PY) -c "import numpy, dolfinx; assert numpy.__file__.startswith('/usr/lib/python3/'), \
		'numpy does not come from Debian: ' + numpy.__file__; \
		print('== stack: dolfinx', dolfinx.__version__, 'numpy', numpy.__version__)"
	@touch $(STAMP)

demo: setup
	@$(VENV)/bin/muscle-fenics run demos/scenes/parallel.toml --out $(DEMO_OUT) --overwrite
	@$(VENV)/bin/muscle-fenics plot $(DEMO_OUT)
	@echo "== demo results: $(DEMO_OUT)/forces.csv, summary.json, fields.xdmf, fibers.xdmf," \
		"plots/forces.png, plots/deformed.png"

lint: setup
	@$(VENV)/bin/ruff check .

# the serial tests on every core (pytest-xdist workers, one process each); the MPI run below
# is one 2-rank job
test-serial: setup
	@$(PY) -m pytest -q -p no:cacheprovider -n auto tests

test-mpi: setup
	@$(MPIRUN) $(PY) -m pytest -q --color=no -p no:cacheprovider tests

test: lint test-serial test-mpi

bench: setup
	@$(PY) benchmarks/run.py --out benchmarks/results

# optional: OpenSim's wheel in a venv of its own (it brings numpy 2, which must never reach the
# project's interpreter), then the wire against Millard's and Thelen's muscles
OPENSIM := opensim==4.6
opensim: setup
	@[ -x .venv-opensim/bin/python ] || $(SYSPY) -m venv .venv-opensim
	@.venv-opensim/bin/python -m pip install -q $(OPENSIM)
	@$(PY) benchmarks/opensim_compare.py --out docs/opensim

clean:
	rm -rf $(VENV) .venv-opensim results .pytest_cache .ruff_cache *.egg-info
