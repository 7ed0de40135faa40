"""Prints the figures of docs/scale-out.md from measurements made by scripts/scale_out.sh.

args: STORE (after ingesting vtest.avi), INGEST_SECONDS (wall time of that ingest),
BENCH_JSON (`crosswatch-bench ingest --json`), CAMERA_TOML, and optionally
INTERSECTIONS CAMERAS_PER_INTERSECTION HOURS_PER_DAY DAYS (default 100 4 24 365).
"""
import glob, json, os, sqlite3, sys, tomllib

store, ingest_s, bench_path, camera_toml = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4]
n_sites, cams, hours_per_day, days = (list(map(int, sys.argv[5:9])) + [100, 4, 24, 365][len(sys.argv[5:9]):])
camera = tomllib.load(open(camera_toml, "rb"))
camera_fps = float(camera["fps"])

db = sqlite3.connect(f"file:{store}/log.sqlite?mode=ro", uri=True)
frames = db.execute("SELECT count(*) FROM frames").fetchone()[0]
footage_s = frames / camera_fps
camera_hours = footage_s / 3600.0

# Bytes per sealed table, from the store's local index of what it sealed (the same
# files its dataset manifests list).
dataset = {}
for table, rows, size, files in db.execute(
        "SELECT table_name, sum(rows), sum(bytes), count(*) FROM segments GROUP BY table_name"):
    dataset[table] = {"rows": rows, "bytes": size, "files": files}
log_bytes = sum(os.path.getsize(p) for p in glob.glob(f"{store}/log.sqlite*"))
log_rows = {t: db.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
            for t in ["frames", "detections", "track_points", "world_points", "objects"]}

bench = json.load(open(bench_path))
stage = {s["stage"]: s["frames_per_s"] for s in bench["stages"]}
k4 = stage["pipeline k = 4"]
k4_motion = stage["pipeline k = 4, motion only"]
two = stage["2 parallel streams, k = 4 (total)"]
cores = os.cpu_count()

def mib(b): return b / 2**20
def gib(b): return b / 2**30
def tib(b): return b / 2**40

print(f"# measured on this machine ({cores} cores), {bench['frames']} frames of {bench['video']}")
print(f"footage: {frames} frames at {camera_fps:g} fps = {footage_s:.1f} s = {camera_hours:.5f} camera-hours")
print(f"ingest wall time (YOLOX nano, k = 4, whole run incl. seal): {ingest_s:.1f} s = {footage_s / ingest_s:.2f}x real time")
print("\n## bytes per camera-hour")
seg_total = 0
for t, v in sorted(dataset.items()):
    seg_total += v["bytes"]
    print(f"dataset {t:18} {v['rows']:8} rows {v['bytes']:10} B  -> {mib(v['bytes'] / camera_hours):8.2f} MiB/camera-hour, {v['bytes'] / max(v['rows'], 1):.1f} B/row")
print(f"dataset total                        -> {mib(seg_total / camera_hours):8.2f} MiB/camera-hour")
print(f"job scratch log.sqlite {log_bytes} B -> {mib(log_bytes / camera_hours):8.2f} MiB/camera-hour  rows: {log_rows}")

print("\n## ingest throughput (crosswatch-bench ingest)")
print(f"pipeline k = 4: {k4:.1f} frames/s = {k4 / camera_fps:.2f} camera-streams per core at {camera_fps:g} fps")
print(f"pipeline k = 4, motion only: {k4_motion:.1f} frames/s = {k4_motion / camera_fps:.2f} streams per core")
print(f"2 parallel streams, k = 4: {two:.1f} frames/s total = {two / 2 / camera_fps:.2f} streams per core when 2 share the machine")
streams_per_core = two / 2 / camera_fps

ch_year = n_sites * cams * hours_per_day * days
print(f"\n## deployment: {n_sites} intersections x {cams} cameras x {hours_per_day} h/day x {days} days = {ch_year} camera-hours")
print(f"dataset per year: {tib(seg_total / camera_hours * ch_year):.3f} TiB ({gib(seg_total / camera_hours * ch_year):.1f} GiB)")
print(f"dataset per site-day (one partition set, what a one-site query reads): {mib(seg_total / camera_hours * cams * hours_per_day):.1f} MiB")
live = n_sites * cams * (hours_per_day / 24.0)
print(f"cores to keep up in real time: {live:.0f} live streams / {streams_per_core:.2f} per core = {live / streams_per_core:.0f} cores")
print(f"core-hours per year of ingest: {ch_year / streams_per_core:.0f}")
print(f"hourly jobs: {n_sites * cams * hours_per_day} per day, each writing {mib(seg_total / camera_hours):.2f} MiB of Parquet and {mib(log_bytes / camera_hours):.1f} MiB of scratch log")
print(f"partitions per year (site x date x camera): {n_sites * days * cams}; files per year with hourly jobs: {n_sites * cams * hours_per_day * days * max(len(dataset), 1)}; manifests: {n_sites * cams * hours_per_day * days * max(len(dataset), 1)}")
