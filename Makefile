# Two commands do everything on a fresh machine (see README):
#   make main   set up .venv, then demos -> dataset -> train -> simulated eval, printing the success rate
#   make test   set up .venv, then run the test suite
VENV := .venv
# lerobot 0.6.1 needs Python 3.12; pyenv shims refuse python3.12 when another version is global.
PYTHON312 := $(shell for p in python3.12 $$(ls -d $$HOME/.pyenv/versions/3.12*/bin/python3.12 2>/dev/null) /usr/bin/python3.12; do \
	$$p -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1 && { echo $$p; break; }; done)
export MUJOCO_GL ?= egl
export TOKENIZERS_PARALLELISM := false

.PHONY: setup ffmpeg-libs main quick test clean

$(VENV)/.installed: pyproject.toml
	@test -n "$(PYTHON312)" || { echo "Python 3.12 not found: lerobot 0.6.1 requires it" >&2; exit 1; }
	$(PYTHON312) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[test]'
	touch $@

setup: $(VENV)/.installed ffmpeg-libs

# torchcodec (pulled by lerobot[dataset]) loads FFmpeg's shared libraries when LeRobot starts; without them every
# LeRobot command prints a ~100-line traceback and falls back to PyAV. apt-get installs them where it can (root or
# passwordless sudo; the release's own FFmpeg, 4 to 8 all load); elsewhere one line says so (docs/install.md).
ffmpeg-libs:
	@if PATH="$$PATH:/sbin:/usr/sbin" ldconfig -p 2>/dev/null | grep -q 'libavdevice\.so\.'; then :; \
	elif command -v apt-get >/dev/null 2>&1 && { [ "$$(id -u)" = 0 ] && sudo= || { sudo -n true 2>/dev/null && sudo=sudo; }; }; then \
		echo "installing FFmpeg's shared libraries for torchcodec (apt-get install ffmpeg)"; \
		$$sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$sudo apt-get install -y -qq --no-install-recommends ffmpeg >/dev/null; \
	else echo "note: FFmpeg's shared libraries are missing and apt-get cannot install them here: LeRobot commands print torchcodec's traceback (harmless, see docs/install.md)"; fi

# ARGG: the recipe that solves Lift within 30 minutes on 2 cores (GraphDDPM: graphdiff-main --policy graphddpm, ~30 min)
main: setup
	$(VENV)/bin/graphdiff-main --policy argg --output-dir outputs/main

quick: setup
	$(VENV)/bin/graphdiff-main --output-dir outputs/quick --quick

# One pytest worker per core, each test file on one worker (its module fixtures are built once); conftest.py gives
# each worker one thread so that N workers do not oversubscribe N cores.
test: setup
	$(VENV)/bin/python -m pytest -q -ra --durations=15 -n auto --maxprocesses 4 --dist loadfile

clean:
	rm -rf outputs
