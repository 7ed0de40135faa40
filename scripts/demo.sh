#!/usr/bin/env bash
# The main job on the bundled sample data, into the embedded default store
# (./crosswatch-store, or $CROSSWATCH_STORE): import the PETS 2009 S2.L1 ground-plane
# trajectories, derive every view, show what a planner asks first, export Parquet,
# and prove the detector on real video.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh

cargo build --quiet --bin crosswatch
cw() { "$CARGO_TARGET_DIR/debug/crosswatch" "$@"; }
DATA="$CROSSWATCH_SHARED/data"

cw init
cw import trajectories "$DATA/pets2009/s2l1_world_gt.csv" --site pets2009 --start 2009-03-31T12:00:00Z
cw derive
echo "== users and observations per class and 15 minutes"
cw query "SELECT site, class, interval_start, users, observations FROM counts ORDER BY interval_start, class"
echo "== speeds per class (m/s)"
cw query "SELECT class, count(*) AS samples, round(approx_percentile_cont(speed_mps, 0.5), 2) AS p50_mps, round(approx_percentile_cont(speed_mps, 0.85), 2) AS p85_mps FROM speeds WHERE speed_mps IS NOT NULL GROUP BY class"
echo "== closest encroachments (observed PET)"
cw query "SELECT object_a, object_b, round(pet_s, 2) AS pet_s, round(x_m, 1) AS x_m, round(y_m, 1) AS y_m FROM pet ORDER BY pet_s LIMIT 5"
echo "== risk pyramid"
cw query "SELECT level, count(*) AS user_instants FROM risk GROUP BY level ORDER BY user_instants DESC"
echo "== video: vtest.avi (PETS 2009 S2.L1 View 001) detected, tracked, mapped and logged"
RUN=$(cw ingest "$DATA/video/vtest.avi" --camera examples/pets2009/view001.toml \
        --model "$DATA/models/yolox_nano_416.onnx" --start 2009-03-31T12:00:00Z --json \
      | "$CROSSWATCH_PYTHON" -c 'import json, sys; s = json.load(sys.stdin); print(s["run_id"]); print(s, file=sys.stderr)')
mkdir -p crosswatch-export
cw export mot --run "$RUN" --class pedestrian --out crosswatch-export/vtest_tracks.txt
echo "== tracking quality against the PETS ground truth (IoU 0.5)"
cw eval mot --gt "$DATA/pets2009/gt.txt" --pred crosswatch-export/vtest_tracks.txt
echo "== a formula variant, a new formula version: TTC only for pairs closing in (docs/validation.md)"
cw derive --set ttc.approaching_only=true
echo "== pictures"
cw report heatmap --site pets2009 --class pedestrian --over examples/pets2009/view001.toml \
   --background "$DATA/video/vtest.avi" --out crosswatch-export/pets_gt_heatmap.png
cw report trajectories --site pets2009-s2l1 --over examples/pets2009/view001.toml \
   --background "$DATA/video/vtest.avi" --out crosswatch-export/vtest_trajectories.png
cw render --run "$RUN" --out crosswatch-export/vtest_annotated.avi --max-frames 200
cw report summary --site pets2009 --interval 15m
echo "== what the approaching-only variant changed (formula version 1 → 2)"
cw report compare --from-version 1 --to-version 2 --site pets2009 --movers 5
cw export parquet --out crosswatch-export
cw check
echo "== movements and screen-line counts through the scene's zones (examples/pets2009/site.toml)"
cw derive --site examples/pets2009/site.toml && cw query "SELECT movement, turn, count(*) AS users FROM movements GROUP BY movement, turn ORDER BY users DESC"
cw query "SELECT line, direction, sum(users) AS users FROM line_counts GROUP BY line, direction ORDER BY line, direction"
cw report zones --site examples/pets2009/site.toml --over examples/pets2009/view001.toml \
   --background "$DATA/video/vtest.avi" --trajectories --out crosswatch-export/pets_zones.png
