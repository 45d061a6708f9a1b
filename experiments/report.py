"""Summaries and figures from results rows (any planner, baseline or expert).

Rows are dicts with the :data:`ldh_jax.instances.results.RESULT_FIELDS` columns plus ``config``
(e.g. ``n4_d10``). Nodes and time are averaged over all maps of a cell (an unsolved map
counts with what it spent); cost and makespan over the solved maps only. "Time" is each
map's own share of the machine (``map_seconds``), or ``wall_time`` for rows without one.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np

VARIANT_ORDER = ("NONE", "DISTANCE", "STEER", "BOTH", "OMPL-RRT", "OMPL-SST", "EXPERT")


def _num(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


def map_time(row) -> float:
    """A row's time [s]: ``map_seconds`` where the row has one, else ``wall_time``."""
    t = _num(row.get("map_seconds"))
    return t if math.isfinite(t) else _num(row.get("wall_time"))


def _order(variants):
    known = [v for v in VARIANT_ORDER if v in variants]
    return known + sorted(set(variants) - set(known))


def cells(rows) -> dict:
    """{(config, planner, variant): stats} with mean/std of nodes, time, cost, makespan."""
    groups = defaultdict(list)
    for r in rows:
        groups[(r.get("config", f"n{r['n_robots']}"), r.get("planner", ""), r["variant"])].append(r)
    out = {}
    for key, rs in groups.items():
        ok = np.array([_num(r["success"]) > 0 for r in rs])
        stat = {"maps": len(rs), "solved": int(ok.sum()), "success_rate": float(ok.mean())}
        for field, subset in (("nodes", None), ("time", None), ("wall_time", None), ("iterations", None),
                              ("cost", ok), ("makespan", ok)):
            vals = np.array([map_time(r) if field == "time" else _num(r[field]) for r in rs])
            if subset is not None:
                vals = vals[subset]
            vals = vals[np.isfinite(vals)]
            stat[field] = (float(vals.mean()), float(vals.std())) if len(vals) else (math.nan, math.nan)
        out[key] = stat
    return out


def markdown_table(rows) -> str:
    stats = cells(rows)
    head = "| config | planner | variant | solved | nodes | time [s] | cost | makespan [s] |\n|---|---|---|---|---|---|---|---|"
    lines = [head]
    for cfg in sorted({k[0] for k in stats}):
        for planner in sorted({k[1] for k in stats if k[0] == cfg}):
            for var in _order({k[2] for k in stats if k[:2] == (cfg, planner)}):
                s = stats[(cfg, planner, var)]
                f = lambda m: "–" if math.isnan(m[0]) else f"{m[0]:.4g} ± {m[1]:.2g}"  # noqa: E731
                lines.append(f"| {cfg} | {planner} | {var} | {s['solved']}/{s['maps']} | {f(s['nodes'])} | "
                             f"{f(s['time'])} | {f(s['cost'])} | {f(s['makespan'])} |")
    return "\n".join(lines) + "\n"


def bar_charts(rows, path: str, title: str = "") -> None:
    """Paper Fig. 3 style: failure rate, nodes, path cost and time per config and variant.

    Bars are means over a cell's maps, error bars one standard deviation (failure rate: its
    binomial standard error); time is each map's own share (``map_seconds``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ldh_jax.instances.viz import save_figure

    stats = cells(rows)
    configs = sorted({(k[0], k[1]) for k in stats})
    variants = _order({k[2] for k in stats})
    panels = (("failure rate", None), ("nodes", "nodes"), ("path cost", "cost"), ("time [s]", "time"))
    fig, axes = plt.subplots(2, 2, figsize=(max(12.0, 1.4 * len(configs)), 7.5))
    axes = axes.ravel()
    width = 0.8 / max(1, len(variants))
    x = np.arange(len(configs))
    for ax, (label, field) in zip(axes, panels):
        for j, var in enumerate(variants):
            means, errs = [], []
            for cfg in configs:
                s = stats.get((*cfg, var))
                if s is None:
                    means.append(np.nan)
                    errs.append(0.0)
                elif field is None:
                    p, n = 1 - s["success_rate"], s["maps"]
                    means.append(p)
                    errs.append(math.sqrt(p * (1 - p) / n) if n else 0.0)
                else:
                    means.append(s[field][0])
                    errs.append(0.0 if math.isnan(s[field][1]) else s[field][1])
            ax.bar(x + (j - (len(variants) - 1) / 2) * width, means, width, yerr=errs, capsize=2, label=var)
        ax.set_xticks(x, [f"{c}\n{p}" if p not in ("", "joint") else c for c, p in configs], fontsize=8)
        ax.set_title(label)
        if field == "nodes":
            ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def config_order(cfg: str) -> tuple:
    """Configurations by robot count, then by name: ``n4_d10``, ``n4_d10_free``, ``n4_d20``, ..., ``n16_d10``."""
    return int(cfg[1:].split("_")[0]), cfg


def policy_table(rows) -> str:
    """Solved maps per configuration: the steer policy alone in closed loop beside each planner variant.

    One column per (planner, variant) of ``rows``, the closed-loop ``rollout`` cells first; a
    cell reads ``solved/maps (mean time s)``, time being each map's own share (``map_seconds``).
    """
    stats = cells(rows)
    cols = sorted({k[1:] for k in stats}, key=lambda c: (c[0] != "rollout", _order([c[1]]), c[1]))
    head = "| config | " + " | ".join(f"{v} ({p})" for p, v in cols) + " |"
    lines = [head, "|---|" + "---|" * len(cols)]
    for cfg in sorted({k[0] for k in stats}, key=config_order):
        cells_ = []
        for p, v in cols:
            s = stats.get((cfg, p, v))
            cells_.append("–" if s is None else f"{s['solved']}/{s['maps']} ({s['time'][0]:.2g} s)")
        lines.append(f"| {cfg} | " + " | ".join(cells_) + " |")
    return "\n".join(lines) + "\n"


def _first(row) -> str:
    return str(row.get("first_rollout") or "")


def attribution(rows) -> dict:
    """{(config, planner, variant): counts} of what gave each cell's solutions.

    ``first``: maps solved by the first rollout from the start (iteration 1, where the cell has one);
    ``failed_first``: maps whose first rollout did not solve them; ``rescued``: of those, the ones the
    search solved later; ``effort``: mean control effort Σ‖u‖²Δt over the solved maps; ``time`` and ``longest``:
    the mean and the longest time per map (:func:`map_time`).
    """
    groups = defaultdict(list)
    for r in rows:
        groups[(r.get("config", f"n{r['n_robots']}"), r.get("planner", ""), r["variant"])].append(r)
    out = {}
    for key, rs in groups.items():
        ok = [_num(r["success"]) > 0 for r in rs]
        has_first = all(_first(r) for r in rs)
        first = sum(o and _first(r) == "solved" and _num(r.get("solution_iteration")) == 1 for o, r in zip(ok, rs))
        failed = [o for o, r in zip(ok, rs) if _first(r) and _first(r) != "solved"]
        effort = np.array([_num(r["cost"]) for o, r in zip(ok, rs) if o])
        effort = effort[np.isfinite(effort)]
        times = np.array([map_time(r) for r in rs])
        out[key] = {"maps": len(rs), "solved": sum(ok), "first": first if has_first else None,
                    "failed_first": len(failed) if has_first else None, "rescued": sum(failed) if has_first else None,
                    "effort": float(effort.mean()) if len(effort) else math.nan,
                    "time": float(np.nanmean(times)) if len(times) else math.nan,
                    "longest": float(np.nanmax(times)) if len(times) else math.nan}
    return out


def heads_of(variant: str) -> str:
    """Which heads a cell binds: 'analytic' (PD and the metric) or 'learned'."""
    return "analytic" if "-analytic" in variant or "heuristics=analytic" in variant else "learned"


def attribution_table(rows, variants=None) -> str:
    """Per configuration and cell: solved maps, those the first rollout solved, ``rescued / failed-first`` (of the
    maps whose first rollout failed, those the search solved later), control effort and time.

    ``variants``: the cells to show, in order (default: every cell with a first rollout: the project's
    BOTH+/STEER+ and POLICY cells). A cell's heads (learned, or the PD controller and the metric in the same
    slot) are a column of their own, so each pair of rows shows what learning adds.
    """
    stats = attribution(rows)
    keys = [k for k in stats if (k[2] in variants if variants else stats[k]["first"] is not None)]
    order = {v: i for i, v in enumerate(variants or ())}
    keys.sort(key=lambda k: (config_order(k[0]), order.get(k[2], len(order)), k[1] != "rollout",
                             k[2].replace("-analytic", ""), heads_of(k[2])))
    where = machines_by(rows, key=lambda r: (r.get("config", ""), r["planner"], r["variant"]))
    letters = machine_keys(where, keys)
    head = " machine |" if len(letters) > 1 else ""
    lines = ["| config | cell | heads | solved | first rollout | rescued / failed-first | control effort | time [s] |" +
             head, "|---|---|---|---|---|---|---|---|" + "---|" * bool(head)]
    for cfg, planner, variant in keys:
        s = stats[(cfg, planner, variant)]
        ran = f" {', '.join(letters[m] for m in where.get((cfg, planner, variant), []))} |" if head else ""
        first = "–" if s["first"] is None else str(s["first"])
        rescued = "–" if s["failed_first"] is None or planner == "rollout" else f"{s['rescued']}/{s['failed_first']}"
        effort = "–" if math.isnan(s["effort"]) else f"{s['effort']:.3g}"
        lines.append(f"| {cfg} | {variant.replace('-analytic', '')} ({planner}) | {heads_of(variant)} | "
                     f"{s['solved']}/{s['maps']} | {first} | {rescued} | {effort} | {s['time']:.2g} |{ran}")
    return "\n".join(lines) + "\n" + machine_legend(letters)


PLUS = "BOTH+-safe-guided-perturb"  # what ``ldh_jax.plan --variant BOTH+`` binds
POLICY_GUIDED = "POLICY-safe-guided"


def plus_table(rows, plus: str = PLUS, policy: str = POLICY_GUIDED) -> str:
    """One row per configuration: BOTH+ with the learned heads beside the PD controller in their slot, and the
    policy alone beside the PD law alone; solved maps (control effort over the solved maps), then what gave
    BOTH+'s solutions (the first rollout, and ``rescued / failed-first``) and its mean and longest time per map."""
    stats = attribution(rows)
    cfgs = sorted({k[0] for k in stats if k[2] in (plus, policy)}, key=config_order)
    analytic = lambda v: v.replace("-safe", "-analytic-safe", 1)  # noqa: E731
    shown = {plus, policy, analytic(plus), analytic(policy)}
    where = machines_by([r for r in rows if r["variant"] in shown])

    def cell(cfg, planner, variant):
        s = stats.get((cfg, planner, variant))
        if s is None:
            return "–"
        effort = "" if math.isnan(s["effort"]) else f" ({s['effort']:.3g})"
        return f"{s['solved']}/{s['maps']}{effort}"

    keys = machine_keys(where, cfgs)
    head = " machine |" if len(keys) > 1 else ""
    lines = ["| config | BOTH+, learned | BOTH+, PD | policy, learned | policy, PD | BOTH+ learned: first rollout | "
             "rescued / failed-first | time [s], mean / longest |" + head, "|---|---|---|---|---|---|---|---|" + "---|" * bool(head)]
    for cfg in cfgs:
        s = stats.get((cfg, "joint", plus))
        first = "–" if s is None or s["first"] is None else str(s["first"])
        rescued = "–" if s is None or s["failed_first"] is None else f"{s['rescued']}/{s['failed_first']}"
        time_ = "–" if s is None else f"{s['time']:.2g} / {s['longest']:.3g}"
        lines.append(f"| {cfg} | {cell(cfg, 'joint', plus)} | {cell(cfg, 'joint', analytic(plus))} | "
                     f"{cell(cfg, 'rollout', policy)} | {cell(cfg, 'rollout', analytic(policy))} | {first} | "
                     f"{rescued} | {time_} |" + (f" {', '.join(keys[m] for m in where[cfg])} |" if head else ""))
    return "\n".join(lines) + "\n" + machine_legend(keys)


NOT_RECORDED = "not recorded (cells from before rows named their machine)"


def machines_by(rows, key=lambda r: r.get("config", "")) -> dict:
    """Each group's machines (the rows' ``machine``, :func:`ldh_jax.core.machine.label`), in first-seen order."""
    where: dict = {}
    for r in rows:
        m = r.get("machine") or NOT_RECORDED
        seen = where.setdefault(key(r), [])
        if m not in seen:
            seen.append(m)
    return where


def machine_keys(where: dict, groups) -> dict[str, str]:
    """A letter per distinct machine (A, B, ...), in the order the table's ``groups`` (its rows) first name them."""
    keys: dict[str, str] = {}
    for group in groups:
        for m in where.get(group, ()):
            keys.setdefault(m, chr(ord("A") + len(keys)))
    return keys


def machine_legend(keys: dict[str, str]) -> str:
    """The line under a table whose rows ran on more than one machine ("" for one machine)."""
    if len(keys) < 2:
        return ""
    return ("\n" + "; ".join(f"machine {k}: {m}" for m, k in keys.items()) +
            ". Under a time budget the solved counts and times are the machine's as much as the planner's.\n")


def expert_table(rows) -> str:
    """The expert's keep rate per configuration of ``train.expert``'s rows, with the reasons of what it dropped."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault("_".join(r["map"].split("_")[:2]), []).append(r)  # n16_d20_s7919_free_0012 -> n16_d20
    lines = ["| config | maps | kept | dropped because |", "|---|---|---|---|"]
    for cfg in sorted(by, key=config_order):
        group = by[cfg]
        kept = sum(r["status"] == "kept" for r in group)
        reasons = Counter(r["reason"] for r in group if r["status"] != "kept")
        why = ", ".join(f"{k} ×{v}" for k, v in sorted(reasons.items())) or "–"
        lines.append(f"| {cfg} | {len(group)} | {kept} ({100 * kept / len(group):.0f}%) | {why} |")
    return "\n".join(lines) + "\n"
