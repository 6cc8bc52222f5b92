# The two commands of the README.  Each creates .venv and installs the project when missing.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: mission demo test bench clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "gainfield needs Python 3.11, found " + sys.version' 
	# Open3D's wheel links the system library libusb-1.0: install it where missing (as root).
	@ldconfig -p | grep -q libusb-1.0 || { [ "$$(id -u)" = 0 ] && (apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null) ; } || { echo "gainfield needs the system library libusb-1.0 (Debian/Ubuntu: sudo apt-get install libusb-1.0-0)"; exit 1; }
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	# The CPU build of torch first (a plain 'torch' would pull a multi-GB CUDA build).
	$(VENV)/bin/python -m pip install -q "torch==2.13.0"
	$(VENV)/bin/python -m pip install -q -e ".[test]"
	touch $(STAMP)

mission: $(STAMP)
	$(VENV)/bin/gainfield mission --scene cabin --variant V6 --seed 0 --out runs/cabin-v6-seed0 --overwrite

demo: $(STAMP)
	$(VENV)/bin/gainfield demo --scene cabin --out runs/demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/render_benchmark.py
	$(VENV)/bin/python benchmarks/tsdf_benchmark.py
	$(VENV)/bin/python benchmarks/nerf_benchmark.py
	$(VENV)/bin/python benchmarks/planner_benchmark.py
	$(VENV)/bin/python benchmarks/gain_field_benchmark.py
	$(VENV)/bin/python benchmarks/mission_benchmark.py

clean:
	rm -rf $(VENV) runs .pytest_cache
