# SAM control stack. `make test` and `make demo` set themselves up first.
PY := .venv/bin/python
SETUP := python3 tools/setup.py

.PHONY: setup test demo bench soak lint colcon-check clean help

help:
	@echo "make setup   create .venv, install pinned deps, build sam_msgs, install packages (idempotent)"
	@echo "make demo    setup + the closed loop on the simulator, every node a process, with its report"
	@echo "make test    setup + every test (unit, in-process ROS, multi-process)"
	@echo "make bench   setup + benchmarks -> bench/results.json and docs/performance.md"
	@echo "make soak    setup + the fault soak: 30 min of simulated time, a drive fault a minute (SOAK_ARGS=--minutes N)"
	@echo "make lint    ruff over the packages"
	@echo "make colcon-check  build every package with colcon and start each node from the install tree"
	@echo "make clean   remove build/ (keeps .venv)"

setup:
	@$(SETUP)

test: setup
	@$(PY) tools/run_tests.py $(PYTEST_ARGS)

demo: setup
	@.venv/bin/sam-demo $(DEMO_ARGS)

bench: setup
	@$(PY) bench/run.py $(BENCH_ARGS)

soak: setup
	@.venv/bin/sam-fault-soak $(SOAK_ARGS)

lint: setup
	@.venv/bin/ruff check .

colcon-check: setup
	@$(PY) tools/colcon_check.py

clean:
	rm -rf build
