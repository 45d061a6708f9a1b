"""Join the per-process outputs of a multi-host ``ldh_jax.plan`` run.

``python -m ldh_jax.merge DIR... [--out OUT]``

Process p of P writes ``DIR/results.<p>.csv`` and ``DIR/summary.<p>.json`` (it planned maps
p, p+P, p+2P, ... of the run's map list). Merging checks that all P parts are there,
interleaves their rows back into the run's map order, and writes ``results.csv`` and
``summary.json`` (counts recomputed, wall time the slowest process's) into each DIR, or,
with ``--out``, joins the parts of every DIR into OUT (solution paths rewritten relative
to OUT; e.g. folders copied back from hosts without a shared file system). A DIR that
already holds a single-process ``results.csv`` and no parts is taken as it is.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
from typing import Optional, Sequence

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_text
from ldh_jax.instances.results import read_results, write_results

_PART = re.compile(r"results\.(\d+)\.csv$")


def _load_json(path: str) -> dict:
    with open(path) as fh:
        return json.load(fh)


def read_parts(directory: str) -> tuple[list[dict], list[dict]]:
    """Rows of one run folder in map order, and its per-process summaries. Raises InputError."""
    parts = {int(m.group(1)): f for f in glob.glob(os.path.join(directory, "results.*.csv"))
             if (m := _PART.search(os.path.basename(f)))}
    if not parts:
        single = os.path.join(directory, "results.csv")
        if not os.path.exists(single):
            raise InputError(directory, None, "holds neither results.<process>.csv parts nor results.csv")
        path = os.path.join(directory, "summary.json")
        return read_results(single), [_load_json(path)] if os.path.exists(path) else []
    summaries = []
    for p in sorted(parts):
        path = os.path.join(directory, f"summary.{p}.json")
        if not os.path.exists(path):
            raise InputError(path, None, "missing: process did not finish (rerun it, then merge)")
        summaries.append(_load_json(path))
    expected = summaries[0].get("processes", len(parts))
    if sorted(parts) != list(range(expected)):
        missing = sorted(set(range(expected)) - set(parts))
        raise InputError(directory, None, f"has parts {sorted(parts)} of {expected} processes; missing {missing}")
    tables = [read_results(parts[p]) for p in range(expected)]
    rows = [t[i] for i in range(max(map(len, tables), default=0)) for t in tables if i < len(t)]  # p + i*P order
    return rows, summaries


def merge(directories: Sequence[str], out: Optional[str] = None) -> list[dict]:
    """Merge each folder in place, or all of them into ``out``; returns the merged rows."""
    targets = [(d, [d]) for d in directories] if out is None else [(out, list(directories))]
    merged: list[dict] = []
    for target, sources in targets:
        rows, summaries = [], []
        for src in sources:
            r, s = read_parts(src)
            for row in r:
                if row.get("solution") and os.path.abspath(src) != os.path.abspath(target):
                    row["solution"] = os.path.relpath(os.path.join(src, row["solution"]), target)
            rows += r
            summaries += s
        seen: set[tuple] = set()
        for row in rows:
            key = (row["map"], row.get("variant", ""), row.get("seed", ""))
            if key in seen:
                raise InputError(target, None, f"map {row['map']!r} appears twice (overlapping runs?)")
            seen.add(key)
        os.makedirs(target, exist_ok=True)
        write_results(os.path.join(target, "results.csv"), rows)
        atomic_write_text(os.path.join(target, "summary.json"), json.dumps(merged_summary(rows, summaries), indent=2) + "\n")
        merged += rows
    return merged


def merged_summary(rows: Sequence[dict], summaries: Sequence[dict]) -> dict:
    from ldh_jax.plan import row_counts

    base = dict(summaries[0]) if summaries else {}
    base.pop("process", None)
    base.update(row_counts(rows))
    walls = [s["wall_time"] for s in summaries if s.get("wall_time") is not None]
    base.update(wall_time=max(walls) if walls else None, processes=len(summaries))
    for key in ("map_seconds", "resumed"):  # per-process sums
        if any(key in s for s in summaries):
            base[key] = sum(s.get(key) or 0 for s in summaries)
    return base


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ldh_jax.merge",
                                 description="Join the parts that the hosts of a multi-host run wrote.")
    ap.add_argument("dirs", nargs="+", help="output folders of ldh_jax.plan runs")
    ap.add_argument("--out", metavar="DIR", default=None, help="join every folder's parts into this one")
    args = ap.parse_args(argv)
    rows = merge(args.dirs, args.out)
    solved = sum(r["success"] in ("1", "True") for r in rows)
    print(f"merged {len(rows)} rows ({solved} solved) into "
          f"{', '.join(os.path.join(d, 'results.csv') for d in ([args.out] if args.out else args.dirs))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
