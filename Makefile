# Two entry points on a fresh machine: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV   := .venv
STAMP  := $(VENV)/.installed.stamp

.PHONY: demo test clean

# (Re)install the project with all its extras whenever pyproject.toml changes.
$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -e ".[all]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cable-sim run scenarios/paper_release_1p543.toml --out results/paper_release_1p543

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

clean:
	rm -rf results build *.egg-info
