# swarmcast: two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV ?= .venv
# CPU wheel on this machine; override e.g. TORCH_SPEC="torch==2.13.0 --index-url ..." for CUDA.
TORCH_SPEC ?= torch==2.13.0
PY := $(VENV)/bin/python
PYTEST_ARGS ?=
# Two pytest workers on the 2-core CI machine; a file's tests stay in one worker (module fixtures).
PYTEST_WORKERS ?= -n 2 --dist loadfile
# One intra-op thread: the batched QP solvers are 2-5x slower with two threads on a 2-core machine.
export OMP_NUM_THREADS ?= 1
# Transparent huge pages for torch's large CPU tensors (one page fault per 2 MiB; docs/dmpc.md §8.2).
export THP_MEM_ALLOC_ENABLE ?= 1

.PHONY: venv demo test bench bench-gpu lint clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q $(TORCH_SPEC)
	$(PY) -m pip install -q -e ".[dev,wandb]"
	touch $@

venv: $(VENV)/.installed

# The pipeline on the tiny preset: dataset, the Table I training rows, closed-loop Table I, tables
# and figures; prints Table I, the report folder and how to open the MLflow UI. --check: fails
# unless the message rows fly with 0 collisions within 10 % of the oracle (the paper's claim).
demo: venv
	@echo "tiny preset (2 training scenarios): the sensing-only rows (CV, LIA, Y-Net, EG) collide at this size; the claim checked is that the message rows fly like the oracle. All rows apart: swarmcast reproduce --preset small"
	$(VENV)/bin/swarmcast reproduce --preset tiny --sweeps table1 --check

# The suite, every docstring example of framework/ and plugins/ included (tests/unit/test_docstring_examples.py);
# bare `pytest` collects the same tests (pyproject.toml keeps tests/benchmarks out of the default run).
# pytest exits 5 when it collects no test: that is not a failure of the suite itself.
test: venv
	$(PY) -m pytest -q $(PYTEST_WORKERS) $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest: no tests collected"; exit 0; fi; exit $$rc

bench: venv
	$(PY) -m pytest tests/benchmarks -m bench -q -s --benchmark-columns=min,mean,median,rounds $(PYTEST_ARGS); \
	rc=$$?; if [ $$rc -eq 5 ]; then echo "pytest: no benchmarks collected"; exit 0; fi; exit $$rc

# The GPU check: QP forward/backward at batch 1400, a 50-scenario closed-loop step and a KKT training
# step on CUDA with the CPU numbers of the same run beside them (under 5 minutes). Needs a CUDA build of
# torch: make bench-gpu TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu128"
bench-gpu: venv
	$(VENV)/bin/swarmcast bench --device cuda --size full --out bench-gpu.json

lint: venv
	$(VENV)/bin/ruff check framework plugins tests

clean:
	rm -rf runs datasets .pytest_cache .benchmarks
