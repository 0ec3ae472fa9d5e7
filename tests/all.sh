#!/usr/bin/env bash
# Every test of the project (the README's test command, what CI runs):
# the Rust workspace, then the Python package, built into a virtual
# environment this script creates from pinned requirements
# (env/python/requirements-ci.txt) and tested with the ecosystem's own
# checkers against the debug `auditrl` binary.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo test --workspace

# Python 3 with venv and pip; a bare Debian or Ubuntu may need them.
if ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then
  if command -v apt-get >/dev/null 2>&1; then
    (apt-get update -q && apt-get install -y -q python3 python3-venv) >/dev/null
  else
    echo "error: the Python tests need python3 with the venv module" >&2
    exit 1
  fi
fi
VENV=target/py-venv
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
# maturin's build backend runs the `maturin` of the PATH: the venv's.
export PATH="$PWD/$VENV/bin:$PATH"
"$VENV/bin/pip" install -q --disable-pip-version-check -r env/python/requirements-ci.txt
"$VENV/bin/pip" install -q --disable-pip-version-check --no-build-isolation ./env/python
cargo build -q --bin auditrl
AUDITRL_BIN="$PWD/target/debug/auditrl" "$VENV/bin/python" -m pytest -q env/python/tests
