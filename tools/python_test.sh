#!/usr/bin/env bash
# The Python package's tests: builds bindings/python from source into a virtual
# environment outside the repository (PyPI and crates.io only; nothing prebuilt of ria),
# then runs pytest bindings/python/tests, the notebook docs/notebooks/explain.ipynb
# included. Installs python3-venv first where it is missing (Debian).
#   tools/python_test.sh            the package, its reports, tape and notebook (~6 min)
#   tools/python_test.sh --captum   also Captum and Quantus against ria (torch from PyPI:
#                                   a download of about 3 GB, ~15 min on a fresh machine)
#   RIA_PYENV=/path reuses an environment.
set -euo pipefail
cd "$(dirname "$0")/.."
captum=0
for arg in "$@"; do
  case "$arg" in
    --captum) captum=1 ;;
    *) echo "python_test: unknown argument $arg (--captum)" >&2; exit 2 ;;
  esac
done
env_dir=${RIA_PYENV:-${TMPDIR:-/tmp}/ria-python-test}
if ! python3 -c 'import venv, ensurepip' 2>/dev/null; then
  echo "python_test: installing python3-venv"
  (apt-get update -qq && apt-get install -y -qq python3-venv) > /dev/null
fi
[[ -x "$env_dir/bin/python" ]] || python3 -m venv "$env_dir"
"$env_dir/bin/pip" install -q --upgrade pip
"$env_dir/bin/pip" install -q numpy pytest pillow tqdm nbclient nbformat ipykernel matplotlib
if (( captum )); then
  "$env_dir/bin/pip" install -q torch torchvision safetensors captum quantus
  export RIA_CAPTUM=1
fi
export RIA_NOTEBOOK=1
# The engine's own binary, for the tests that hold the package to the command line.
cargo build --release --quiet
"$env_dir/bin/pip" install -q ./bindings/python
"$env_dir/bin/python" -m pytest -q -W ignore::DeprecationWarning bindings/python/tests
