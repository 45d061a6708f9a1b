"""The learned heads' numbers in one markdown report, from committed files only.

``python -m experiments.heads_report [--heads docs/results/heads] [--closed-loop docs/results/closed_loop]
[--readme docs/heads.md]``

Reads the data manifest (``train.data``), the steer and distance training summaries
(``train.steer``, ``train.distance``), the DAgger round's manifest and its closed-loop
comparison, and the closed-loop table (``experiments.closed_loop``), and writes
``HEADS/heads.md``. With ``--readme`` (and ``--card``) it also replaces that file's section
between ``<!-- heads:begin -->`` and ``<!-- heads:end -->`` with the same text, so the
numbers of docs/heads.md and the card are the files' numbers (``python -m experiments.claims --docs``
does the same for every generated section) (``tests/test_heads_report.py``
checks that they agree).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_text, read_json

BEGIN, END = "<!-- heads:begin -->", "<!-- heads:end -->"


def _json(path: str) -> dict:
    return read_json(path, "file")


def _csv(path: str) -> list[dict]:
    try:
        with open(path) as fh:
            return list(csv.DictReader(fh))
    except OSError as err:
        raise InputError(path, None, f"missing or unreadable ({type(err).__name__})") from None


def _data_table(manifest: dict) -> list[str]:
    lines = ["| config | maps | kept | time-stretched | points |", "|---|---|---|---|---|"]
    stats = manifest["stats"]
    for tag in sorted((t for t in stats if t != "total"), key=lambda t: (int(t[1:].split("_")[0]), t)):
        st = stats[tag]
        lines.append(f"| {tag} | {st['maps']} | {st['kept']} | {st['retried']} | {st['points']:,} |")
    t = stats["total"]
    lines.append(f"| total | {t['maps']} | {t['kept']} | {t['retried']} | {t['points']:,} |")
    return lines


def _dagger_table(before: list[dict], after: list[dict]) -> list[str]:
    lines = ["| robots | density | safety layer | maps | success before (shipped) | success after the round |",
             "|---|---|---|---|---|---|"]
    key = lambda r: (r["policy"], r["safety"], int(r["robots"]), float(r["density"]))  # noqa: E731
    then = {key(r): r for r in before}
    for r in sorted(after, key=lambda r: (int(r["robots"]), float(r["density"]), r["safety"])):
        b = then.get(key(r))
        if r["policy"] != "learned" or b is None:
            continue
        lines.append(f"| {r['robots']} | {float(r['density']):.0%} | {r['safety']} | {r['maps']} |"
                     f" {float(b['success_rate']):.0%} | {float(r['success_rate']):.0%} |")
    return lines


def _failed_round(fail_dir: str) -> list[str]:
    """The DAgger round on failed rollouts only, when its folder is committed (else nothing)."""
    if not os.path.isdir(fail_dir):
        return []
    dag = _json(os.path.join(fail_dir, "dagger_manifest.json"))
    steer = _json(os.path.join(fail_dir, "steer_summary.json"))
    before = _csv(os.path.join(fail_dir, "validation_shipped.csv"))
    after = _csv(os.path.join(fail_dir, "validation_after.csv"))
    st, rolls = dag["settings"], dag["policy_rollouts_this_run"]
    failed = sum(v["maps"] - v["success"] for v in rolls.values())
    maps = sum(v["maps"] for v in rolls.values())
    t = dag["stats"]["total"]
    val = _json(os.path.join(fail_dir, "validation_settings.json"))
    return [
        f"A DAgger round on failures only (`{os.path.join(fail_dir, 'dagger_manifest.json')}`, `--only-failed`):"
        f" of {maps} rollouts behind the safety layer (seed {st['seed']}), the {failed} that failed gave"
        f" {st['end_states']} states each, {st['before_end'][0]:g}–{st['before_end'][1]:g} s before their end (at a"
        f" timeout: where the policy stalls), {t['kept']} of {t['maps']} expert starts were kept, {t['points']:,}"
        f" labels. The head retrained on the expert data and both rounds ({steer['points']:,} points, validation MSE of"
        f" the exported epoch {steer['best_val_loss']:.4g}) against the shipped head, both behind the layer, on validation maps"
        f" ({val['maps']} per config, seed {val['seed']}, not the reported maps). Within the intervals at this"
        " width; the shipped head is trained on the same data with a wider network (candidates below):",
        "",
        *_dagger_table(before, after),
        "",
    ]


def _network(model: dict) -> str:
    modes = model.get("modes", 1)  # candidates trained with the multi-mode option, since removed (docs/notes)
    text = f"{model['psi_hidden'][0]} wide, latent {model['latent']}"
    return text + (f", {modes} modes" if modes > 1 else "")


def _candidates(cand_dir: str) -> list[str]:
    """The steer-head candidates on validation maps, when their folder is committed (else nothing)."""
    if not os.path.isdir(cand_dir):
        return []
    manifest = _json(os.path.join(cand_dir, "candidates.json"))
    configs = [(4, 0.1), (4, 0.2), (8, 0.1), (8, 0.2)]
    head = " | ".join(f"{n}r/{d:.0%}" for n, d in configs)
    lines = [f"| head | data | network | points | val. loss (exported epoch) | {head} |",
             "|---|---|---|---|---|" + "---|" * len(configs)]
    maps = seed = None
    for name in manifest["order"]:
        d = os.path.join(cand_dir, name)
        summary = _json(os.path.join(d, "steer_summary.json"))
        model = _json(os.path.join(d, "model_config.json"))
        val = _json(os.path.join(d, "validation_settings.json"))
        maps, seed = val["maps"], val["seed"]
        rows = {(int(r["robots"]), float(r["density"])): r for r in _csv(os.path.join(d, "validation.csv"))
                if r["policy"] == "learned" and r["safety"] == "on"}
        data = summary["data"] if isinstance(summary["data"], list) else [summary["data"]]
        cells = [f"{float(rows[c]['success_rate']):.0%} [{float(rows[c]['ci_low']):.0%}, {float(rows[c]['ci_high']):.0%}]"
                 if c in rows else "" for c in configs]
        tag = f"**{name}** (shipped)" if name == manifest["shipped"] else name
        note = manifest.get("notes", {}).get(name)
        lines.append(f"| {tag}{': ' + note if note else ''} | {' + '.join(os.path.basename(x) for x in data)} |"
                     f" {_network(model)} | {summary['points']:,} | {summary['best_val_loss']:.4g} | {' | '.join(cells)} |")
    return [
        f"Steer-head candidates (`{cand_dir}`), each behind the safety layer on the same validation maps ({maps} per"
        f" config, seed {seed}, not the reported maps); success with bootstrap 95% CIs. A multi-mode head's loss is"
        " its winner-take-all loss, not an MSE:",
        "",
        *lines,
        "",
    ]


def report(heads_dir: str, closed_loop_dir: str) -> str:
    data = _json(os.path.join(heads_dir, "data_manifest.json"))
    steer = _json(os.path.join(heads_dir, "steer_summary.json"))
    dist = _json(os.path.join(heads_dir, "distance_summary.json"))
    dag_dir = os.path.join(heads_dir, "dagger_round")
    dag = _json(os.path.join(dag_dir, "dagger_manifest.json"))
    dag_steer = _json(os.path.join(dag_dir, "steer_after_dagger_summary.json"))
    before = _csv(os.path.join(dag_dir, "closed_loop_before.csv"))
    after = _csv(os.path.join(dag_dir, "closed_loop_after.csv"))
    with open(os.path.join(closed_loop_dir, "closed_loop.md")) as fh:
        closed = fh.read().strip()
    s = data["settings"]
    tr = dist["train_rollouts"]
    arrived = sum(v["robots_arrived"] for v in tr.values())
    runs = sum(v["robot_runs"] for v in tr.values())
    ok = sum(v["success"] for v in tr.values())
    maps = sum(v["maps"] for v in tr.values())
    dt = dag["stats"]["total"]
    lines = [
        f"Expert data (`{os.path.join(heads_dir, 'data_manifest.json')}`): samples every {s['sample_period']} s"
        f" until each robot's own arrival, each labelled with the expert's mean acceleration over the"
        f" {s['label_hold']} s it is held; {s['noise_copies']} noisy copies per sample (σ_p {s['noise_position']} m,"
        f" σ_v {s['noise_velocity']} m/s, tracking gains k_p {s['track_kp']}, k_d {s['track_kd']});"
        f" corridor clearance {s['expert']['refine']['eps']} m; a time-stretched plan's points weigh"
        f" {s['stretch_weight']}^retries.",
        "",
        *_data_table(data),
        "",
        f"Steer head: {steer['points']:,} points"
        + (f" ({' + '.join(os.path.basename(x) for x in steer['data'])})" if isinstance(steer.get("data"), list) else "")
        + (f", Deep Sets {_network(steer['model'])}" if "model" in steer else "")
        + f", {steer['n_train']:,} train / {steer['n_val']:,} validation"
        f" (split by {steer.get('split', 'point')}), {steer['epochs_done']} epochs in {steer['train_seconds_total']:.0f} s,"
        f" validation MSE of the exported epoch {steer['best_val_loss']:.4g}.",
        "",
        f"Distance head: {dist['points']:,} cost-to-go points from {arrived:,} of {runs:,} robots that arrived in"
        f" rollouts of the steer head{' behind the safety layer' if dist.get('safety') else ''} on {maps:,}"
        f" training maps ({ok:,} rollouts finished for every robot); validation MSE of the exported epoch {dist['best_val_loss']:.4g};"
        f" Spearman {dist['spearman']:.3f} on {dist['heldout_points']:,} held-out rollout points:",
        "",
        "| held-out rollouts | points | Spearman |", "|---|---|---|",
        *[f"| {k} | {v['points']:,} | {v['spearman']:.3f} |" for k, v in sorted(dist["spearman_by_config"].items())],
        "",
        f"One DAgger round (`{os.path.join(dag_dir, 'dagger_manifest.json')}`): {dt['maps']} visited states of the"
        f" steer head's rollouts became expert starts, {dt['kept']} were kept, {dt['points']:,} labels (the visited"
        f" states only, weight {dag['settings']['data']['point_weight']}). The 64-wide head retrained on the expert data"
        f" plus these ({dag_steer['points']:,} points) was not better than the one before the round on the same 50"
        " held-out maps per config:",
        "",
        *_dagger_table(before, after),
        "",
        *_failed_round(os.path.join(heads_dir, "dagger_failed")),
        *_candidates(os.path.join(heads_dir, "candidates")),
        f"Closed loop, each policy alone on 100 held-out maps per configuration (`{closed_loop_dir}`):",
        "",
        closed,
    ]
    return "\n".join(lines) + "\n"


def replace_section(text: str, body: str) -> str:
    if BEGIN not in text or END not in text:
        raise InputError(None, "README", f"has no {BEGIN} ... {END} section")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{body}{END}{tail}"


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.heads_report", description=__doc__.split("\n")[0])
    ap.add_argument("--heads", default="docs/results/heads", help="folder of the heads' training records")
    ap.add_argument("--closed-loop", default="docs/results/closed_loop", help="folder of the closed-loop results")
    ap.add_argument("--readme", default=None, help="also regenerate this README's heads section")
    ap.add_argument("--card", default=None, help="also regenerate the heads section of this CARD.md")
    args = ap.parse_args(argv)
    body = report(args.heads, args.closed_loop)
    atomic_write_text(os.path.join(args.heads, "heads.md"), body)
    for path in (args.readme, args.card):
        if path:
            with open(path) as fh:
                text = fh.read()
            atomic_write_text(path, replace_section(text, body))
    print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
