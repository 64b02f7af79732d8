#!/usr/bin/env bash
# Regenerate the lock files from pyproject.toml's ranges and constraints.txt's pins:
#   requirements/lock.txt      what the package needs to run, with the [jax] extra (the JAX learners
#                              of `backend = "sbx"`) and the [contrib] one (sb3-contrib's algorithms):
#                              the image's runtime stage
#   requirements/lock-dev.txt  that plus the [dev] extra (the Makefile's venv, CI)
# with pip-tools' pip-compile, run from a throw-away venv of requirements/tools.txt.
#
#   requirements/compile.sh                          # keep every pin that still fits
#   requirements/compile.sh --upgrade-package ray    # move one package
#   requirements/compile.sh --upgrade                # move everything the ranges allow
#
# torch's line carries its release only (torch==2.13.0): PyTorch publishes one wheel per build
# of a release (2.13.0+cpu, 2.13.0+cu126, ...), and the installers pick the build, the CPU one
# unless asked (the Makefile's TORCH, the Dockerfile's TORCH argument). The resolution itself runs
# against the CPU build (constraints.txt), so the lock holds no CUDA libraries.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
tools=$(mktemp -d)
trap 'rm -rf "$tools"' EXIT
"$python" -m venv "$tools"
"$tools/bin/python" -m pip install -q -r requirements/tools.txt

torch=$(sed -n 's/^torch==//p' constraints.txt)
index=()
# The CPU build from pip's own indexes where they have it (a machine with a local wheel), from
# PyTorch's CPU index otherwise (PyPI has only the CUDA build of a Linux release).
if ! "$tools/bin/python" -m pip download -q --no-deps -d "$tools/torch" "torch==$torch" >/dev/null 2>&1; then
  index=(--extra-index-url https://download.pytorch.org/whl/cpu)
fi
compile=("$tools/bin/pip-compile" --quiet --allow-unsafe --strip-extras --no-emit-index-url
         --no-emit-find-links "${index[@]}" -c constraints.txt)
export CUSTOM_COMPILE_COMMAND="requirements/compile.sh"
"${compile[@]}" "$@" --extra jax --extra contrib -o requirements/lock.txt pyproject.toml requirements/pip.in
# The dev set is resolved inside the runtime set, so the two agree on every shared package.
"${compile[@]}" "$@" --extra jax --extra contrib --extra dev -c requirements/lock.txt -o requirements/lock-dev.txt pyproject.toml requirements/pip.in
sed -i 's/^torch==\([^+ ]*\)+[^ ]*/torch==\1/' requirements/lock.txt requirements/lock-dev.txt
echo "requirements/compile.sh: $(grep -c '^[A-Za-z]' requirements/lock.txt) runtime and" \
     "$(grep -c '^[A-Za-z]' requirements/lock-dev.txt) dev pins written"
