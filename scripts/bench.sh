#!/usr/bin/env bash
# The benchmark, from the optimised (release) build: `scripts/bench.sh [bench args]`,
# e.g. `--quick`, `--positions 1000000,10000000`, or `--ingest VIDEO --model M.onnx`.
# Performance targets are judged on this build; the test build (debug profile) keeps
# overflow and debug-assertion checks and is slower. The first release build takes a
# while (about 40 minutes on 2 cores); later ones are incremental.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh

cargo build --release --quiet --bin crosswatch
exec "$CARGO_TARGET_DIR/release/crosswatch" bench "$@"
