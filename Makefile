# twsbr: the two commands of the README are `make run` and `make test`.
VENV   := .venv
PY     := $(VENV)/bin/python
TWSBR  := $(VENV)/bin/twsbr
ROBOT  ?= robots/paper.toml
BUILD  ?= build

.PHONY: setup run synth audit test clean

setup: $(VENV)/.twsbr-installed
$(VENV)/.twsbr-installed: pyproject.toml tools/bootstrap.sh
	bash tools/bootstrap.sh

run: setup                      ## the main job on the default robot
	$(TWSBR) run --robot $(ROBOT) --build $(BUILD)

synth: setup
	$(TWSBR) synth --robot $(ROBOT) -o $(BUILD)/gains.json

audit: setup
	$(TWSBR) audit --robot $(ROBOT)

test: setup                     ## the test suite
	$(PY) -m pytest -q

clean:
	rm -rf $(BUILD)
