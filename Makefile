# The two-command quick start: `make demo` and `make test`. Each sets itself up.
VENV := .venv
PY := $(VENV)/bin/python
NAVMEM := $(VENV)/bin/navmem
export HF_HUB_OFFLINE := 1
export TOKENIZERS_PARALLELISM := false

.PHONY: setup demo test towers bench clean

$(VENV)/.installed: pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

setup: $(VENV)/.installed

demo: setup
	$(NAVMEM) demo --out runs/demo

test: setup
	$(PY) -m pytest -q -n 2 --dist loadfile

# the two pretrained vision towers astra-cpu and hiermem-cpu read by default (about 20 min each on 2 cores)
towers: setup
	$(NAVMEM) train vision-cpu --out runs/vision-dinov3 --minutes 20
	$(NAVMEM) train vision-cpu --out runs/vision-siglip --minutes 20 --set policy.kind=siglip

bench: setup
	$(NAVMEM) bench sim
	$(NAVMEM) bench memory

clean:
	rm -rf runs .pytest_cache
