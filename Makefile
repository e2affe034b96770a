# Two entry points on a fresh machine: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV   := .venv
STAMP  := $(VENV)/.installed.stamp

.PHONY: demo test clean

# (Re)install the project with all its extras whenever pyproject.toml changes, then compile the
# numba kernel once (cached on disk) so that the first simulation starts at once.
$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -e ".[all]"
	$(VENV)/bin/python -c "from cable_core import warm_up; print(f'numba kernel ready in {warm_up():.1f} s')"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cable-sim run scenarios/paper_release_1p543.toml --out results/paper_release_1p543

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

clean:
	rm -rf results build *.egg-info
