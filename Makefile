# Two commands do all the set-up: `make demo` and `make test`. Each installs what is missing.
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.bagbc-installed
EXTRAS  ?= ray,wandb,stats

.PHONY: setup test demo bench clean

$(STAMP): pyproject.toml scripts/install.sh scripts/system-deps.sh
	BAGBC_EXTRAS=$(EXTRAS) VENV=$(VENV) scripts/install.sh
	@touch $@

setup: $(STAMP)

test: setup
	scripts/system-deps.sh
	$(BIN)/bagbc doctor
	$(BIN)/python -m pytest -q --durations=15  # the slowest tests in every log: the suite must stay under 12 minutes

demo: setup
	scripts/system-deps.sh
	$(BIN)/bagbc doctor
	$(BIN)/bagbc demo

bench: setup
	scripts/system-deps.sh
	$(BIN)/python benchmarks/run.py $(BENCH_ARGS)  # BENCH_ARGS="--record results/speed/speed.json" keeps the figures for the speed page

clean:
	rm -rf $(VENV) bench-out demo-out

