#!/usr/bin/env bash
# The Python package's tests: builds bindings/python from source into a virtual
# environment outside the repository (PyPI and crates.io only; nothing prebuilt of ria),
# then runs pytest bindings/python/tests. Installs python3-venv first where it is
# missing (Debian).
#   tools/python_test.sh            (RIA_PYENV=/path reuses an environment)
set -euo pipefail
cd "$(dirname "$0")/.."
env_dir=${RIA_PYENV:-${TMPDIR:-/tmp}/ria-python-test}
if ! python3 -c 'import venv, ensurepip' 2>/dev/null; then
  echo "python_test: installing python3-venv"
  (apt-get update -qq && apt-get install -y -qq python3-venv) > /dev/null
fi
[[ -x "$env_dir/bin/python" ]] || python3 -m venv "$env_dir"
"$env_dir/bin/pip" install -q --upgrade pip
"$env_dir/bin/pip" install -q numpy pytest pillow
# The engine's own binary, for the tests that hold the package to the command line.
cargo build --release --quiet
"$env_dir/bin/pip" install -q ./bindings/python
"$env_dir/bin/python" -m pytest -q bindings/python/tests
