# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[all,test]"
	touch $(STAMP)

# the whole reproduction in quick mode (Figs. 9-12 in full, Figs. 3b, 6-8 and 13-15 as smoke
# runs) into out/, then the page out/report/index.html; figure sets already complete in out/
# are reused (delete out/ for a fresh run, or run `magflex figures deformation|robots` in full)
demo: $(STAMP)
	$(BIN)/magflex report --out out/report --runs out --quick

test: $(STAMP)
	MPLBACKEND=Agg $(BIN)/python -m pytest -q -n 2

bench: $(STAMP)
	$(BIN)/pip install --quiet magpylib-material-response || true  # optional peer for one benchmark
	$(BIN)/pip install --quiet "pyelastica>=0.3" || true  # the peer of bench_pyelastica.py
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) out build src/*.egg-info
