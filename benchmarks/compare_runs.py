"""Compares two runs' metrics.csv cell by cell (the wall-clock ``fps`` column aside).

Used to check that a change keeps training identical: run the same command
from two checkouts, then::

    python benchmarks/compare_runs.py RUN_A RUN_B

It prints the number of differing cells, the largest relative difference, and
the held-out figures of both runs' eval.json; exit code 1 if any cell differs.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path


def compare(a: Path, b: Path) -> dict:
    def rows(run: Path) -> list[dict]:
        with (run / "metrics.csv").open(newline="") as f:
            return list(csv.DictReader(f))

    ra, rb = rows(a), rows(b)
    columns = [c for c in ra[0] if c != "fps"]
    differ, worst = 0, 0.0
    for x, y in zip(ra, rb, strict=False):
        for c in columns:
            if x[c] != y.get(c):
                differ += 1
                u, v = float(x[c] or "nan"), float(y.get(c) or "nan")
                if math.isfinite(u) and math.isfinite(v) and u != 0:
                    worst = max(worst, abs(u - v) / abs(u))
    evals = {}
    for name, run in (("a", a), ("b", b)):
        final = run / "eval.json"
        if final.is_file():
            e = json.loads(final.read_text())
            evals[name] = {k: e[k] for k in ("coverage", "collision_rate", "reward")}
    return {
        "rows": (len(ra), len(rb)),
        "differing_cells": differ,
        "max_relative_difference": worst,
        "eval": evals,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_a", type=Path)
    parser.add_argument("run_b", type=Path)
    args = parser.parse_args()
    result = compare(args.run_a, args.run_b)
    print(json.dumps(result, indent=2))
    sys.exit(1 if result["differing_cells"] or result["rows"][0] != result["rows"][1] else 0)


if __name__ == "__main__":
    main()
