# satphase: one-command set-up, demo, tests and benchmarks.
#   make demo   set up from nothing, then run the live demo on the default scenario
#   make test   set up if needed, then run the whole test suite (what CI runs)
#   make test-fast  the quick tier: not the slow, ROS-node or style tests (markers in setup.cfg)
#   make lint   flake8, isort and mypy (tools/lint.py; test/test_style.py runs the same)
#   make bench  set up if needed, then run the benchmarks (bench/)
VENV      := .venv
PY        := $(VENV)/bin/python
STAMP     := $(VENV)/.satphase-installed
PYTEST_ARGS ?=

.PHONY: setup demo test test-fast lint bench clean

setup: $(STAMP)

# The editable install builds the compiled kernel (satphase/core/_rkmk.c) in place; without a
# C compiler it goes on with the Python kernel, and the last line says which runs. The modules
# are byte-compiled as pip compiles an install's (an editable one gets none where
# PYTHONDONTWRITEBYTECODE is set: every process would compile what it imports, about 0.2 s of
# a replay's start-up; a module edited later is compiled again by the process importing it).
$(STAMP): requirements.txt requirements-test.txt setup.py satphase/core/_rkmk.c
	@set -e; \
	if [ ! -x $(PY) ]; then \
	  interp=$$(tools/find_python312.sh); \
	  echo "creating $(VENV) with $$interp"; \
	  "$$interp" -m venv $(VENV); \
	fi; \
	$(PY) -m pip install --disable-pip-version-check -q -r requirements.txt -r requirements-test.txt; \
	$(PY) -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation -e .; \
	$(PY) -m compileall -q satphase; \
	test -x $(VENV)/bin/satphase; \
	$(VENV)/bin/satphase --version | sed -n 's/^kernel: /satphase set up; kernel: /p'; \
	touch $(STAMP)

demo: setup
	$(VENV)/bin/satphase demo

test: setup
	$(PY) -m pytest -q $(PYTEST_ARGS)

test-fast: setup
	$(PY) -m pytest -q -m "not slow and not ros and not style" $(PYTEST_ARGS)

lint: setup
	$(PY) tools/lint.py

bench: setup
	$(PY) bench/run.py

clean:
	rm -rf $(VENV) build *.egg-info out satphase/core/_rkmk*.so
