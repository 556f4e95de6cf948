#!/usr/bin/env bash
# The Python package's tests: builds bindings/python from source into a virtual
# environment outside the repository (PyPI and crates.io only; nothing prebuilt of ria),
# then runs pytest bindings/python/tests, the notebook docs/notebooks/explain.ipynb
# included. Installs python3-venv first where it is missing (Debian).
#   tools/python_test.sh            the package, its reports, tape and notebook (~3 min)
#   tools/python_test.sh --captum   also Captum and Quantus against ria (torch from PyPI:
#                                   a download of about 3 GB, ~15 min on a fresh machine)
#   --only env|wheel|test           one stage: the environment and its packages, the
#                                   wheel built and installed, or pytest (.ci/run
#                                   installs the environment while the suite compiles)
#   RIA_PYENV=/path reuses an environment.
set -euo pipefail
cd "$(dirname "$0")/.."
captum=0
stages="env wheel test"
while (( $# )); do
  case "$1" in
    --captum) captum=1 ;;
    --only)
      [[ "${2:-}" =~ ^(env|wheel|test)$ ]] || { echo "python_test: --only takes env, wheel or test" >&2; exit 2; }
      stages=$2
      shift ;;
    *) echo "python_test: unknown argument $1 (--captum, --only env|wheel|test)" >&2; exit 2 ;;
  esac
  shift
done
env_dir=${RIA_PYENV:-${TMPDIR:-/tmp}/ria-python-test}
if [[ " $stages " == *" env "* ]]; then
  if ! python3 -c 'import venv, ensurepip' 2>/dev/null; then
    echo "python_test: installing python3-venv"
    (apt-get update -qq && apt-get install -y -qq python3-venv) > /dev/null
  fi
  [[ -x "$env_dir/bin/python" ]] || python3 -m venv "$env_dir"
  "$env_dir/bin/pip" install -q --upgrade pip
  "$env_dir/bin/pip" install -q maturin numpy pytest pytest-xdist pillow tqdm nbclient nbformat ipykernel matplotlib
  if (( captum )); then
    "$env_dir/bin/pip" install -q torch torchvision safetensors captum quantus
  fi
fi
if [[ " $stages " == *" wheel "* ]]; then
  # In the engine's target directory: the package is a member of the engine's workspace
  # and its crates resolve to the engine's features and profile (kernels/Cargo.toml), so
  # the engine's compiled crates, ria and ria-kernels included, are reused and only PyO3,
  # numpy and the bindings compile (as a workspace of its own, ria and ria-kernels
  # compiled again: their package path is part of each build's hash).
  # Without build isolation: the environment's maturin (on PATH for pip's build hook)
  # builds it, instead of one pip downloads into a build environment of its own.
  PATH="$env_dir/bin:$PATH" CARGO_TARGET_DIR="$PWD/target" \
    "$env_dir/bin/pip" install -q --no-build-isolation ./bindings/python
fi
if [[ " $stages " == *" test "* ]]; then
  (( captum )) && export RIA_CAPTUM=1
  export RIA_NOTEBOOK=1
  # The engine's own binary, for the tests that hold the package to the command line.
  cargo build --release --quiet
  # Two workers, each file's tests on one (its module fixtures made once): the notebook
  # beside the other files, whose ria calls fill the cores the notebook's kernel start,
  # imports and plotting leave idle.
  "$env_dir/bin/python" -m pytest -q -n 2 --dist loadfile -W ignore::DeprecationWarning bindings/python/tests
fi
