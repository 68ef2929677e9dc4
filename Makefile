# imulab: `make run` and `make test` work from a fresh clone (see README.md).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
HOST    ?= 127.0.0.1
PORT    ?= 8000
# PostgreSQL used by `make test` for the second pass; empty skips it.
PG_URL  ?= postgresql+psycopg://postgres@127.0.0.1:5432/test
# bash for pipefail: a pass's exit status is pytest's, not that of the line prefixer.
SHELL   := /bin/bash

.PHONY: setup run test test-sqlite test-postgres bench chromium postgres clean

KERNELS := backend/imulab/core/allan.py backend/imulab/core/nav.py backend/imulab/devices/gx3.py backend/imulab/core/fastcsv.py \
           backend/imulab/core/fusion.py backend/imulab/core/fastjson.py backend/imulab/core/decimal_scan.py
WARM    := $(VENV)/.warm

setup: $(STAMP) $(WARM)

# Compile the numba kernels once into their on-disk cache (__pycache__) so that no
# request of a server pays the compilation (~1 s); redone when a kernel changes.
$(WARM): $(STAMP) $(KERNELS)
	$(BIN)/python -c "from imulab.core import allan, fastcsv, fastjson, fusion, nav; from imulab.devices import gx3; allan.warm_up(); nav.warm_up(); gx3.warm_up(); fastcsv.warm_up(); fastjson.warm_up(); fusion.warm_up()"
	touch $(WARM)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

run: setup
	$(BIN)/imulab db upgrade
	$(BIN)/imulab serve --host $(HOST) --port $(PORT) --simulate

# Debian's Chromium for the browser tests; never a downloaded browser build.
chromium:
	@test -x /usr/bin/chromium || { \
	  echo "installing Debian chromium for the browser tests"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null \
	  || echo "WARNING: could not install chromium; browser tests will be skipped"; }

postgres:
	@pg_isready -q -h 127.0.0.1 -p 5432 2>/dev/null || { \
	  echo "starting PostgreSQL"; \
	  pg_ctlcluster --skip-systemctl-redirect $$(ls /etc/postgresql) main start || true; \
	  for i in 1 2 3 4 5 6 7 8 9 10; do pg_isready -q -h 127.0.0.1 -p 5432 && break; sleep 1; done; }

# The two passes run side by side: much of a pass is waiting (browsers, simulated devices
# paced by their clocks, job workers), so two on 2 cores take ~38 min instead of ~52 in turn.
# Each line says its pass; `make test-sqlite` / `make test-postgres` run one alone.
test: setup chromium postgres
	$(MAKE) --no-print-directory -j2 test-sqlite test-postgres

test-sqlite: setup
	set -o pipefail; IMULAB_TEST_DATABASE=sqlite $(BIN)/python -m pytest -q --durations=20 2>&1 \
	  | sed -u 's/^/[sqlite] /'

# Second pass: everything that touches the database, against PostgreSQL; browser journeys
# whose storage the API tests cover run once, in the first pass (tests/e2e/conftest.py ONCE).
test-postgres: setup postgres
	set -o pipefail; IMULAB_TEST_DATABASE=$(PG_URL) $(BIN)/python -m pytest -q --durations=20 \
	  -m "not slow and not browser_once" tests/app tests/e2e 2>&1 | sed -u 's/^/[postgres] /'

bench: setup
	for f in bench/*.py; do echo "== $$f"; $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) var/*.db* .pytest_cache
