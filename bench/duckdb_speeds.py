"""DuckDB side of `crosswatch-bench derive`: runs the speeds view's SQL (as crosswatch
generates it) over the same sealed Parquet segments, and checks DuckDB's result
against crosswatch's.

Usage: duckdb_speeds.py REQUEST.json  (written by the bench), prints one JSON object.
The request holds: files (the trajectory_points segments), sql (the speeds view's
SELECT over a `positions` view), threads, runs, and datafusion_sorted (a Parquet file
of crosswatch's object_id, t_s, speed_mps ordered by object_id, t_s).
"""

import json
import sys
import time

import duckdb
import pyarrow.compute as pc
import pyarrow.parquet as pq


def main() -> None:
    with open(sys.argv[1], encoding="utf-8") as f:
        req = json.load(f)
    con = duckdb.connect()
    con.execute(f"SET threads = {int(req['threads'])}").fetchall()
    files = ", ".join("'" + p.replace("'", "''") + "'" for p in req["files"])
    con.execute(
        "CREATE VIEW positions AS SELECT site, object_id, class, t_s, x_m, y_m, run_key, source_track_id "
        f"FROM read_parquet([{files}])"
    ).fetchall()
    seconds = []
    for _ in range(int(req["runs"])):
        start = time.perf_counter()
        # Materialise every column of the result, as crosswatch's side collects it.
        con.execute(f"CREATE OR REPLACE TEMP TABLE speeds AS {req['sql']}").fetchall()
        seconds.append(time.perf_counter() - start)
    rows = con.execute("SELECT count(*) FROM speeds").fetchall()[0][0]

    # The same speeds to 1e-9, row by row in (object_id, t_s) order.
    ours = con.sql(
        "SELECT object_id, t_s, speed_mps FROM speeds ORDER BY object_id, t_s"
    ).to_arrow_table()
    theirs = pq.read_table(req["datafusion_sorted"])
    same_keys = ours.num_rows == theirs.num_rows and all(
        ours.column(c).equals(theirs.column(c)) for c in ("object_id", "t_s")
    )
    max_diff = None
    nulls_equal = False
    if same_keys:
        a, b = ours.column("speed_mps"), theirs.column("speed_mps")
        nulls_equal = a.is_null().equals(b.is_null())
        diff = pc.max(pc.abs(pc.subtract(a, b))).as_py()
        max_diff = 0.0 if diff is None else diff
    print(
        json.dumps(
            {
                "duckdb_version": duckdb.__version__,
                "threads": int(req["threads"]),
                "rows": rows,
                "seconds": seconds,
                "same_rows_and_keys": same_keys,
                "same_nulls": nulls_equal,
                "max_abs_speed_diff_mps": max_diff,
            }
        )
    )


if __name__ == "__main__":
    main()
