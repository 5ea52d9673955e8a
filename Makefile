# Two commands for a fresh machine:  make demo  (the main job)  and  make test  (the test suite).
# Both set up everything first: Debian packages, .venv, torch (CPU wheel) and the project.

VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed
# gcc + libc6-dev build the decoder kernel once per machine (scale_render/model/decoder_kernel.c)
APT_PACKAGES := libegl1 libgl1 xvfb xauth xdotool gcc libc6-dev
# Pinned: a bare "torch" would resolve to a multi-GB CUDA build; 2.13.0 is the CPU wheel on disk.
TORCH  := torch==2.13.0
OUT    ?= out/demo

.PHONY: demo test lint setup apt clean-venv

demo: $(STAMP)
	$(VENV)/bin/scale-render demo --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile

# the architecture contract (pyproject: [tool.importlinter]) and the linter; .ci/run runs both
lint: $(STAMP)
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

setup: $(STAMP)

apt:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" -eq 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml | apt
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q "$(TORCH)"
	$(PIP) install -q "$(TORCH)" -e ".[test,viewer,lint]"
	# anny without its warp-lang requirement: the torch LBS path needs only what is listed above.
	$(PIP) install -q --no-deps "anny==0.6.2"
	@touch $(STAMP)

clean-venv:
	rm -rf $(VENV)
