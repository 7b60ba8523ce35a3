# make demo | test | test-app | lint | build | bench [BENCH=name]; BPY=lts selects Blender 4.5 LTS (Python 3.11).
BPY ?= latest
VENV_DIR := $(if $(filter lts,$(BPY)),.venv-lts,.venv)
PY = $(VENV_DIR)/bin/python

.PHONY: venv demo test test-app lint build bench clean

venv:
	@scripts/venv.sh $(BPY) >/dev/null

demo: venv
	$(PY) -m petct_fusion demo --out out/demo

test: venv
	$(PY) -m pytest tests -q -ra --durations=20 --ignore=tests/app

# The real Blender application (../shared/tools/blender-app; needs root): sets it up if
# needed, builds and installs the extension, runs tests/app.
test-app: venv
	$(PY) -m pytest tests/app -q -ra --durations=20

lint: venv
	@$(PY) -m pip install --quiet --disable-pip-version-check -r requirements/lint.txt
	$(PY) -m ruff check .

build: venv
	$(PY) scripts/build.py --out dist

bench: venv
	@$(PY) -m pip install --quiet --disable-pip-version-check -r requirements/bench.txt
	$(PY) scripts/bench.py $(BENCH)

clean:
	rm -rf dist out wheels
