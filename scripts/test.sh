#!/usr/bin/env bash
# Install forklift-station with its test tools and run the whole test suite.
# Used by the README's test command and by .ci/run. Exit code 5 from pytest (no tests ran)
# counts as a failure. The tests run in FORKLIFT_TEST_WORKERS (default 2) pytest-xdist workers, one
# test file per worker at a time (--dist loadfile: a file's module-scoped servers are started once and
# its tests run in file order; long files first, see tests/conftest.py); FORKLIFT_TEST_WORKERS=0 runs them in this process. Arguments go on to
# pytest (a later -n overrides).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "warning: chromium not found; browser tests will fail (apt-get install chromium)" >&2
  fi
fi
python3 -m pip install -q -c constraints.txt -e '.[test,bench]'
python3 -m ruff check .
set +e
workers="${FORKLIFT_TEST_WORKERS:-2}"
if [ "$workers" = "0" ]; then
  python3 -m pytest "$@"
else
  python3 -m pytest -n "$workers" --dist loadfile --no-loadscope-reorder "$@"
fi
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "pytest collected no tests: failing" >&2
  exit 1
fi
exit "$rc"
