#!/usr/bin/env python3
"""Executes every notebook in this folder headless against $CROSSWATCH_EXPORT.

    CROSSWATCH_EXPORT=crosswatch-export python notebooks/run_all.py [--out DIR]

Each notebook runs top to bottom in a fresh `python3` kernel (nbclient) with
MPLBACKEND=Agg; the stored notebooks are never modified. With --out DIR the executed
copies (outputs included) are written there. Exits 0 when every cell of every notebook
ran, 1 when a cell raised, 2 on a usage error.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

HERE = Path(__file__).resolve().parent
CELL_TIMEOUT_S = 600


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="write executed copies of the notebooks here")
    args = parser.parse_args()

    export = os.environ.get("CROSSWATCH_EXPORT")
    if not export:
        print("CROSSWATCH_EXPORT is not set: point it at a folder written by "
              "`crosswatch export parquet --out DIR`", file=sys.stderr)
        return 2
    if not Path(export).is_dir():
        print(f"{export}: CROSSWATCH_EXPORT is not a folder", file=sys.stderr)
        return 2
    os.environ["CROSSWATCH_EXPORT"] = str(Path(export).resolve())
    os.environ["MPLBACKEND"] = "Agg"

    notebooks = sorted(HERE.glob("*.ipynb"))
    if not notebooks:
        print(f"{HERE}: no notebooks", file=sys.stderr)
        return 2
    failed = 0
    for path in notebooks:
        nb = nbformat.read(path, as_version=4)
        client = NotebookClient(
            nb,
            timeout=CELL_TIMEOUT_S,
            kernel_name="python3",
            resources={"metadata": {"path": str(HERE)}},
        )
        started = time.monotonic()
        try:
            client.execute()
            status = "ok"
        except CellExecutionError as e:
            failed += 1
            status = "FAILED"
            print(f"{path.name}: a cell raised:\n{e}", file=sys.stderr)
        except Exception as e:  # kernel died, timeout, …
            failed += 1
            status = "FAILED"
            print(f"{path.name}: {type(e).__name__}: {e}", file=sys.stderr)
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            nbformat.write(nb, args.out / path.name)
        cells = sum(1 for c in nb.cells if c.cell_type == "code")
        print(f"{path.name}: {status} ({cells} code cells, {time.monotonic() - started:.1f} s)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
