#!/usr/bin/env bash
# The measurements behind docs/scale-out.md, on this machine: ingest the PETS 2009
# clip (vtest.avi) with YOLOX, time it, benchmark ingest throughput, and print the
# per-camera-hour and deployment figures (scripts/scale_out.py). Optional arguments:
# INTERSECTIONS CAMERAS_PER_INTERSECTION HOURS_PER_DAY DAYS (default 100 4 24 365).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh

# CROSSWATCH_BIN: an already built binary (skips the build).
if [ -z "${CROSSWATCH_BIN:-}" ]; then
  cargo build --workspace --all-targets --quiet
fi
CW="${CROSSWATCH_BIN:-$CARGO_TARGET_DIR/debug/crosswatch}"
BENCH="$(dirname "$CW")/crosswatch-bench"
FRAMES="${BENCH_FRAMES:-300}"
DATA="$CROSSWATCH_SHARED/data"
MODEL="$DATA/models/yolox_nano_416.onnx"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT

t0=$(date +%s.%N)
"$CW" --store "$WORK/store" ingest "$DATA/video/vtest.avi" --camera examples/pets2009/view001.toml \
  --model "$MODEL" --start 2009-03-31T12:00:00Z --json > "$WORK/ingest.json"
t1=$(date +%s.%N)
"$BENCH" ingest "$DATA/video/vtest.avi" --model "$MODEL" --frames "$FRAMES" \
  --json --results "$WORK/bench" > "$WORK/bench.json"
echo "load average during the run: $(cut -d' ' -f1-3 /proc/loadavg)"
"$CROSSWATCH_PYTHON" scripts/scale_out.py "$WORK/store" "$("$CROSSWATCH_PYTHON" -c "print($t1 - $t0)")" \
  "$WORK/bench.json" examples/pets2009/view001.toml "$@"
