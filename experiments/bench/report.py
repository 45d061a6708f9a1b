"""The guided benchmark's JSON as README text, and the issue's ratios from its rows.

:func:`markdown_guided` fills a ``<!-- bench:begin FILE -->`` section (``experiments.claims
--readme``), :func:`markdown_ratios` a ``<!-- ratios:begin FOLDER -->`` one (repeated runs side by
side); :func:`guided_ratios` is what ``experiments.bench.throughput`` stores under
``guided_ratios``. Both read the rows only.
"""

from __future__ import annotations

import json
import os

from ldh_jax.planner.heuristics import VARIANTS


PATHS = ("scan", "ahead")  # the nearest searches the guided benchmark times (EngineConfig.nn "brute" and "ahead")


def current_rows(rows: list[dict]) -> list[dict]:
    """The rows of the searches the planner has, their ``path`` as it is named now: files written before the
    rename say ``new`` for the scan, and their other paths (``old``, ``index``) measured code that is gone
    (docs/notes/2026-12-20-removed-search-paths.md)."""
    renamed = [{**r, "path": {"new": "scan"}.get(r["path"], r["path"])} for r in rows]
    return [r for r in renamed if r["path"] in PATHS]


def markdown_guided(path: str) -> str:
    """The guided-expansion table of one benchmark JSON, for ``<!-- bench:begin FILE -->`` sections.

    Iterations/s are :func:`rate`'s (the median call); the nearest-search component is shown for the
    brute-force scan and the search ahead, and the rest of the step's parts (each timed as its own
    kernel) for the search ahead. Rows of removed paths are left out (:func:`current_rows`).
    """

    with open(path) as fh:
        result = json.load(fh)
    rows = current_rows(result.get("guided", []))
    by = {}
    for r in rows:
        by.setdefault((r["N"], r["live"], r["B"], r["variant"]), {})[r["path"]] = r
    fmt = lambda v, spec=",.0f": "" if v is None else format(v, spec)  # noqa: E731
    ratio = lambda a, b: f"{a / b:.2f}×" if a is not None and b else ""  # noqa: E731
    parts = ("heads_ms", "edge_ms", "insert_ms")
    split = lambda r: " / ".join(f"{r[p]:.3f}" for p in parts) if r and all(p in r for p in parts) else ""  # noqa: E731
    kinds = {}
    for r in rows:
        kinds.setdefault(r.get("trees", "synthetic"), set()).add(r["N"])
    trees = "; ".join(f"{kind} for N = {', '.join(map(str, sorted(ns)))}" for kind, ns in sorted(kinds.items()))
    lines = [f"Machine: {result['machine']}, jax {result['jax']}, load average {result['load_average']:.1f} at the"
             f" start; trees: {trees}.", "",
             "| N | live nodes | B | variant | scan it/s | ahead it/s | ahead / scan | nearest ms (scan → ahead)"
             " | ahead split ms (heads / edge / insert) | scan bound it/s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (n, live, b, variant), paths in sorted(by.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2],
                                                                           VARIANTS.index(kv[0][3]))):
        rates = {p: rate(r) for p, r in paths.items()}
        near = " → ".join(fmt(paths[p]["nearest_ms"], ".3f") for p in PATHS if p in paths)
        any_row = next(iter(paths.values()))
        lines.append(f"| {n} | {live:,} | {b} | {variant} | {fmt(rates.get('scan'))} | {fmt(rates.get('ahead'))} |"
                     f" {ratio(rates.get('ahead'), rates.get('scan'))} | {near} | {split(paths.get('ahead'))} |"
                     f" {fmt(any_row['scan_bound_iterations_per_s'])} |")
    if result.get("ompl"):
        lines += ["", "The OMPL peer on the first bench map of each N (one propagation and its collision check"
                  " per OMPL step; an iteration here is one propagation and its exact edge check): "
                  + "; ".join(f"{o['planner']} N = {o['N']}: {o['propagations_per_s']:,.0f} propagations/s"
                              for o in result["ompl"]) + "."]
        against = ompl_comparison(rows, result["ompl"])
        if against:
            lines += ["", against]
    ratios = guided_ratios(rows)  # from the rows, by this module's rule (older files stored means)
    if ratios:
        lines += ["", "Ratios (`bench_report.guided_ratios` of the rows): " + "; ".join(f"`{k}` {v:.2f}" for k, v in ratios.items()) + "."]
    return "\n".join(lines) + "\n"


def ompl_comparison(rows: list[dict], ompl: list[dict]) -> str:
    """One sentence per N: in how many B = 1 ``ahead`` rows the search ahead iterates faster than the
    OMPL peer propagates on that N's map, and which rows do not (variant, live nodes, rate)."""
    parts = []
    for o in ompl:
        mine = [r for r in rows if r["N"] == o["N"] and r["B"] == 1 and r["path"] == "ahead"]
        if not mine:
            continue
        slower = sorted((r for r in mine if rate(r) < o["propagations_per_s"]),
                        key=lambda r: (VARIANTS.index(r["variant"]), r["live"]))
        text = f"N = {o['N']}: faster than {o['planner']} in {len(mine) - len(slower)} of {len(mine)} rows"
        if slower:
            text += " (not " + ", ".join(f"{r['variant']} at {r['live']:,} nodes, {rate(r):,.0f} it/s" for r in slower)
            text += f", against {o['propagations_per_s']:,.0f} propagations/s)"
        parts.append(text)
    return ("The search ahead (`ahead`, B = 1) against the OMPL peer: " + "; ".join(parts) + ".") if parts else ""


def markdown_plain(path: str) -> str:
    """The plain-RRT section of one benchmark JSON (``--sections plain``), for ``<!-- plain:begin FILE -->``:
    throughput by B and N, the step times by capacity and by live nodes, and memory (a file of code before
    one kernel served every tree size has step times by prefix tier instead)."""
    with open(path) as fh:
        result = json.load(fh)
    lines = [f"Machine: {result['machine']}, jax {result['jax']}, load average {result['load_average']:.1f} at the"
             f" start; plain RRT (NONE) on trees of capacity {result['capacity']:,}.", "",
             "| B | N | step [ms] | expansions/s | valid nodes/s | vs B = 1 |", "|---|---|---|---|---|---|"]
    for r in result["throughput"]:
        lines.append(f"| {r['B']} | {r['N']} | {r['step_ms']:.3f} | {r['expansions_per_s']:,.0f} | {r['nodes_per_s']:,.0f} |"
                     f" {r['speedup_vs_B1']:.1f}× |")
    cap = result["capacity_step_ms"]
    small, big = cap["4096"]["step_ms"], cap["65536"]["step_ms"]
    if "growing" in result:
        b = result["growing"][0].get("B")
        tiers = (f"By live nodes ({'B = %d, ' % b if b else ''}capacity 64k): "
                 + ", ".join(f"{t['live_nodes']:,} {t['step_ms']:.2f} ms" for t in result["growing"]))
    else:
        tiers = "By prefix tier (capacity 64k): " + ", ".join(f"{t['prefix'] // 1024}k {t['step_ms']:.2f} ms"
                                                              for t in result["prefix_tiers"])
    mem = result["memory"]
    lines += ["", f"- Step time at ~1k live nodes (N = 4): {small:.3f} ms at capacity 4k, {big:.3f} ms at 64k (ratio"
              f" {result['capacity_ratio']:.2f}; target ≤ 1.5). {tiers}.",
              f"- Memory: B = 100 maps × 16 robots × 50k capacity is estimated at"
              f" {result['paper_scale_estimate_bytes'] / 1e9:.1f} GB (printed before allocating; a batch over the limit"
              f" is refused with a one-line error); the benchmark's peak RSS"
              + (" after allocating and running it" if not result.get("quick") else " (quick run: not allocated)")
              + f" was {mem['rss_peak_mb'] / 1024:.1f} GB."]
    return "\n".join(lines) + "\n"


def markdown_ratios(folder: str) -> str:
    """The ``guided_ratios`` of every benchmark JSON in ``folder``, a row per file (by name), a column per ratio."""
    names = sorted(f for f in os.listdir(folder) if f.endswith(".json"))
    runs = []
    for name in names:
        with open(os.path.join(folder, name)) as fh:
            result = json.load(fh)
        runs.append((name, guided_ratios(result["guided"]) if "guided" in result else result.get("guided_ratios", {})))
    keys = list(dict.fromkeys(k for _, ratios in runs for k in ratios))  # first appearance
    lines = ["| file | " + " | ".join(f"`{k}`" for k in keys) + " |", "|---|" + "---|" * len(keys)]
    for name, ratios in runs:
        lines.append(f"| {name} | " + " | ".join(f"{ratios[k]:.2f}" if k in ratios else "" for k in keys) + " |")
    return "\n".join(lines) + "\n"


def rate(row: dict) -> float:
    """A row's iterations/s, of its median call.

    The median, because one slow call (a pause of the process, seen at 30 ms in a row of
    1 ms calls) moves the mean of a handful of calls far more than a ratio can afford.
    """
    return row["iterations_per_s"]


def guided_ratios(rows: list[dict]) -> dict:
    """The benchmark's two figures of merit, where the rows hold them, from :func:`rate`.

    ``BOTH_N8_30k_B{b}_ahead_over_scan``: 8 robots, BOTH, 30k nodes, the search ahead against the
    scan; ``{variant}_N4_B{b}_{path}_1k_over_30k``: what 4 robots lose from 1k to 30k live nodes.
    """
    out = {}
    rows = current_rows(rows)
    pick = lambda **kw: next((r for r in rows if all(r[k] == v for k, v in kw.items())), None)  # noqa: E731
    for b in sorted({r["B"] for r in rows}):
        scan, ahead = (pick(variant="BOTH", N=8, live=30000, B=b, path=p) for p in PATHS)
        if scan and ahead:
            out[f"BOTH_N8_30k_B{b}_ahead_over_scan"] = rate(ahead) / rate(scan)
        for v in VARIANTS:
            for path in PATHS:
                small, big = pick(variant=v, N=4, live=1000, B=b, path=path), pick(variant=v, N=4, live=30000, B=b, path=path)
                if small and big:
                    out[f"{v}_N4_B{b}_{path}_1k_over_30k"] = rate(small) / rate(big)
    return out
