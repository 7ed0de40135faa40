#!/usr/bin/env bash
# The benchmarks, from the optimised (release) build: `scripts/bench.sh SUBCOMMAND [args]`,
# e.g. `derive --quick`, `derive --positions 1000000,10000000`, or
# `ingest VIDEO --model M.onnx` (docs/bench.md).
# Performance targets are judged on this build; the test build (debug profile) keeps
# overflow and debug-assertion checks and is slower. The first release build takes a
# while (about 40 minutes on 2 cores); later ones are incremental.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh

# The planner benchmark starts `crosswatch` itself: build both, side by side.
cargo build --release --quiet -p crosswatch -p crosswatch-bench
exec "$CARGO_TARGET_DIR/release/crosswatch-bench" "$@"
