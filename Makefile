# panicle-bench: `make test` and `make demo` bootstrap everything on a fresh Debian machine.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
DEB_PKGS := libosmesa6 libgl1 libegl1 libusb-1.0-0
# Optional: headless Chromium for the report's browser test (skipped without it).
DEB_OPTIONAL := chromium
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: setup test demo bench-render bench clean

setup: $(STAMP)

# Re-run the install only when the dependency list changes: seconds when done.
$(STAMP): pyproject.toml constraints/overrides.txt
	@missing=""; for p in $(DEB_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi
	@for p in $(DEB_OPTIONAL); do dpkg -s $$p >/dev/null 2>&1 || { SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  { $$SUDO apt-get update -qq >/dev/null 2>&1; DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$p >/dev/null 2>&1; } || echo "note: optional $$p not installed"; }; done
	@[ -x $(VPY) ] || $(PY) -m venv $(VENV)
	@# torch first, from the CPU wheel, so nothing resolves a CUDA build.
	$(VPY) -m pip install -q --disable-pip-version-check "torch==2.13.0" uv
	@# uv honours --override, which replaces pyrender's PyOpenGL==3.1.0 pin.
	$(VENV)/bin/uv pip install -q --python $(VPY) --override constraints/overrides.txt -e ".[test,dask]"
	@# Bytecode written once here: with PYTHONDONTWRITEBYTECODE set (as on this project's machines) every
	@# process would otherwise recompile what it imports (sklearn + open3d: about 4 s per command).
	@$(VPY) -m compileall -q -j 0 "$$($(VPY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" >/dev/null 2>&1 || true
	@touch $(STAMP)

# Style and layers first (seconds), then the suite.
test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/pytest -q

demo: setup
	PYOPENGL_PLATFORM=osmesa $(VENV)/bin/panicle demo --out demo-out --tier tiny

bench-render: setup
	$(VPY) -m bench.perf.render

clean:
	rm -rf $(VENV) demo-out .pytest_cache
