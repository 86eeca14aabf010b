#!/usr/bin/env bash
# Regenerate the sample bags in bags/ (used by the replay and CLI tests).
#   tools/make_sample_bags.sh            (uses .venv/bin/satphase, else `satphase` on PATH)
# Deterministic: the same code gives the same bytes (stamps start at the fixed simulation
# epoch 2026-01-01T00:00:00Z; no wall clock is involved).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
satphase="$here/.venv/bin/satphase"
[ -x "$satphase" ] || satphase="$(command -v satphase)"
mkdir -p "$here/bags"
# antenna_axis3: 60 s at 20 Hz, two loops of Pi about the major axis (~140 KB).
"$satphase" simulate antenna_axis3 --duration 60 --rate 20 --overwrite \
    -o "$here/bags/antenna_axis3_60s.mcap"
"$satphase" info "$here/bags/antenna_axis3_60s.mcap"
