"""Planner throughput with the map axis sharded over 1 vs several devices.

``python -m experiments.bench.sharding [--batches 16 64] [--devices 1 2] [--out DIR]``

Measures expansions/s of the engine's chunk (plain RRT, N=4 paper maps, trees below 1k
nodes, compile excluded; the same measurement as ``bench_throughput``) for each batch
size B and device count D. Each setting runs in a fresh process: on CPU the devices are
forced host devices (``--xla_force_host_platform_device_count``, which must be set before
JAX starts), on an accelerator the real local ones. One extra process measures D = 1
without forcing, the plain single-device baseline. Prints a table and writes JSON.

On CPU, D forced devices share the same cores: XLA's CPU backend may already use several
cores for one device, so the ratio says what sharding adds on top, not a core count.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys

from ldh_jax.core.errors import cli_main


def child(batches: list[int], devices: list[int], robots: int) -> list[dict]:
    """Runs in the measuring process (XLA_FLAGS already set by the parent)."""
    import jax

    from experiments.bench.throughput import throughput
    from ldh_jax.core.distributed import local_mesh
    from ldh_jax.generate import generate_maps
    from ldh_jax.planner import PlannerConfig, bind_variant

    config = bind_variant("NONE", PlannerConfig(capacity=4096)).config
    maps = generate_maps(robots, 0.1, max(batches), 0)
    dev = jax.local_devices()[0]
    rows = []
    for d in devices:
        for b in batches:
            r = throughput(maps[:b], config, mesh=local_mesh(d))
            r.update(B=b, N=robots, devices=d, local_devices=jax.local_device_count(),
                     device_kind=f"{dev.platform}:{dev.device_kind}")
            rows.append(r)
            print(json.dumps(r), flush=True)
    return rows


def _run(batches, devices, robots, force: int | None) -> list[dict]:
    env = dict(os.environ)
    if force:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={force}").strip()
    cmd = [sys.executable, "-m", "experiments.bench.sharding", "--child", "--robots", str(robots),
           "--batches", *map(str, batches), "--devices", *map(str, devices)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode:
        raise SystemExit(f"bench child failed:\n{proc.stderr[-3000:]}")
    rows = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    for r in rows:
        r["forced_devices"] = force
    return rows


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.sharding", description=__doc__.split("\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 64], help="batch sizes")
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2], help="device counts")
    ap.add_argument("--robots", type=int, default=4, help="robot count")
    ap.add_argument("--out", default="runs/bench", metavar="DIR", help="folder for sharding.json")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args.batches, args.devices, args.robots)
        return 0
    # The parent never starts JAX (on a GPU it would hold memory the children need).
    load0 = os.getloadavg()[0]
    plain = _run(args.batches, [1], args.robots, force=None)
    sharded = _run(args.batches, args.devices, args.robots, force=max(args.devices))
    kind = plain[0]["device_kind"]
    print(f"# bench_sharding on {kind}, {os.cpu_count()} CPU cores, {platform.processor() or platform.machine()}; "
          f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f}")
    print(f"{'B':>4} {'N':>3} {'D':>3} {'step ms':>9} {'expansions/s':>13} {'vs plain D=1':>13} {'vs D=1 same proc':>17}")
    table = []
    for b in args.batches:
        base = next(r for r in plain if r["B"] == b)
        one = next(r for r in sharded if r["B"] == b and r["devices"] == 1)
        for r in [base] + [r for r in sharded if r["B"] == b]:
            label = f"{r['devices']}" + ("" if r["forced_devices"] else "*")
            row = dict(B=b, N=r["N"], devices=r["devices"], forced_devices=r["forced_devices"], step_ms=r["step_ms"],
                       expansions_per_s=r["expansions_per_s"],
                       ratio_vs_plain=r["expansions_per_s"] / base["expansions_per_s"],
                       ratio_vs_one_device=r["expansions_per_s"] / one["expansions_per_s"])
            table.append(row)
            print(f"{b:>4} {r['N']:>3} {label:>3} {r['step_ms']:>9.3f} {r['expansions_per_s']:>13.0f} "
                  f"{row['ratio_vs_plain']:>12.2f}x {row['ratio_vs_one_device']:>16.2f}x", flush=True)
    print("(* plain process without forced devices; others share one process with "
          f"{max(args.devices)} {'forced host' if kind.startswith('cpu') else 'local'} devices)")
    result = {"machine": kind, "cpu_cores": os.cpu_count(), "load_average": [load0, os.getloadavg()[0]],
              "table": table, "raw": plain + sharded}
    from experiments.bench.throughput import write_json  # imports JAX but starts no backend

    write_json(os.path.join(args.out, "sharding.json"), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
