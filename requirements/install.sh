#!/bin/sh
# The project's Python environment, installed one way: `make install` runs these steps, and so
# does the image (deploy/Dockerfile), in the same order; tests/deploy checks that they do.
#
#   requirements/install.sh torch PIP           torch, pinned, before anything can pull another
#   requirements/install.sh hcsp PIP [EXTRA]    the project (editable) with its extras, plus EXTRA
#
# PIP: the pip of the environment to install into. TORCH_INDEX: a package index to take torch
# from (the image's TORCH=cpu sets PyTorch's CPU index); unset or empty, pip's configured
# indexes are used (PyPI's torch is a CUDA build).
set -eu

# On the development machines this pin is a CPU build on local disk; a bare `torch`, or another
# version, resolves to a multi-GB CUDA build on PyPI.
TORCH_PIN="torch==2.13.0"
# postgres: the league database on clusters; envs: the Gymnasium and PettingZoo wrappers.
EXTRAS="postgres,envs"

step=${1:?usage: requirements/install.sh torch|hcsp PIP [EXTRA]}
pip=${2:?usage: requirements/install.sh torch|hcsp PIP [EXTRA]}
here=$(cd "$(dirname "$0")/.." && pwd)

case "$step" in
  torch)
    if [ -n "${TORCH_INDEX:-}" ]; then
      "$pip" install "$TORCH_PIN" --index-url "$TORCH_INDEX"
    else
      "$pip" install "$TORCH_PIN"
    fi
    ;;
  hcsp)
    "$pip" install -e "$here[$EXTRAS${3:+,$3}]"
    ;;
  *)
    echo "requirements/install.sh: unknown step '$step' (expected torch or hcsp)" >&2
    exit 2
    ;;
esac
