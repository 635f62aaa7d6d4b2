#!/usr/bin/env bash
# Packaging smoke test (CI): build the wheel, install it outside the checkout, and use it from there.
# Proves that presets ship as package data, that no experiment code is installed as a top-level
# package, and that `convert` works from the installed package alone. Uses .venv's dependencies.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
ROOT=$PWD
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
.venv/bin/python -m pip wheel -q --no-deps --no-build-isolation -w "$TMP/dist" . 2> >(grep -v "^WARNING: Location" >&2)
WHEEL=$(ls "$TMP"/dist/spikingsim-*.whl)
.venv/bin/python -m pip install -q --no-deps --target "$TMP/site" "$WHEEL" 2> >(grep -v "^WARNING: Location" >&2)
test ! -e "$TMP/site/training" || { echo "check_wheel: the wheel installs a top-level 'training' package" >&2; exit 1; }
cd "$TMP"
PYTHONPATH="$TMP/site" "$ROOT/.venv/bin/python" - "$TMP/site" <<'PY'
import sys, torch, spikingsim
site = sys.argv[1]
assert spikingsim.__file__.startswith(site), f"imported {spikingsim.__file__}, not the installed wheel"
names = spikingsim.preset_names()
assert {"spikingsim", "released-code", "ifm", "pss", "emulated_vidar_monitor", "vidar_calibrated"} <= set(names), names
for name in names:
    s = spikingsim.simulate(torch.full((1, 8, 8), 0.5), 40, name, seed=0)
    assert s.shape == (40, 1, 8, 8) and s.dtype == torch.bool and s.any(), name
from spikingsim.simulation import kernel
assert kernel.available(), "the wheel carries no usable compiled kernel"
assert kernel.__file__.startswith(site)
from spikingsim.diagnosis import statistics
assert statistics.compiled_features(), "the wheel carries no usable diagnosis feature library"
print(f"check_wheel: {len(names)} presets simulate from {spikingsim.__file__}; compiled kernel and feature library loaded")
PY
PYTHONPATH="$TMP/site" "$ROOT/.venv/bin/python" -m spikingsim convert --dataset mnist --split test --limit 64 \
  --frames 20 --seed 0 --out "$TMP/mnist64.h5" --no-progress
PYTHONPATH="$TMP/site" "$ROOT/.venv/bin/python" -m spikingsim info "$TMP/mnist64.h5" > "$TMP/info.txt"
grep -q "rng_version: 2" "$TMP/info.txt" || { cat "$TMP/info.txt" >&2; echo "check_wheel: convert did not use the compiled kernel" >&2; exit 1; }
echo "check_wheel: ok ($(basename "$WHEEL"))"
