#!/usr/bin/env bash
# The main job: set up .venv, then simulate the embedded test chart and convert MNIST test digits
# to an HDF5 spike dataset, with pictures under out/demo/. Extra arguments go to scripts/demo.py.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
exec .venv/bin/python scripts/demo.py "$@"
