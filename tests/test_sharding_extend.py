"""Two forced CPU devices at sizes where the search-ahead path, the encoding cache and the policy extensions run.

Before ``distributed.varying``, a ``while_loop`` whose initial carry held fresh zeros (``only_if``,
the extension's rollout, the safety layer's Dykstra corrections) failed to trace under ``shard_map``:
its carry types did not match. The learned closed loop behind the layer is checked here too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def test_both_plus_none_and_learned_both_plan_the_same_on_two_devices_past_the_ahead_threshold(tmp_path):
    out = tmp_path / "out.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    proc = subprocess.run([sys.executable, os.path.join(HERE, "sharding_extend_worker.py"), str(out)],
                          cwd=os.path.dirname(HERE), env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())
    for variant in ("BOTH+", "NONE", "BOTH"):
        assert res[f"{variant}/1"] == res[f"{variant}/2"], variant
    # BOTH with the shipped heads at the default capacity: split heads, so each tree keeps their
    # node encodings (the engine logs when it turns that cache off), and trees past the ahead threshold.
    assert res["BOTH/cacheable"] == [True, True]
    assert not any("cache off" in line for d in (1, 2) for line in res[f"BOTH/{d}/log"])
    assert max(r[2] for r in res["BOTH/1"]) > 1024
    assert max(r[2] for r in res["BOTH+/1"]) > 1024 - 64  # trees past the first size class: the ahead pass ran
    assert max(r[2] for r in res["NONE/1"]) > 1024  # past the first size class (1k): the search-ahead path
    # Under an ample time limit on 2 devices (sharding_extend_worker.TIME_LIMIT, 2 s) every map ends within its
    # share (loose: the machine is shared), and a map that ran past its first call had its step caps sent to the
    # devices, laid out as the batch is; caps that do not bind leave the plans those of the iteration budgets.
    timed, plans = res["BOTH+/timed"], res["BOTH+/2"]
    assert all(reason in ("", "timeout") and seconds <= 1.5 * 2.0 for _, reason, seconds, _ in timed), timed
    assert any(iterations > res["BOTH+/steps_per_call"] for _, _, _, iterations in timed), timed
    assert [[s, i] for s, _, _, i in timed if s] == [[p[0], p[1]] for p, t in zip(plans, timed) if t[0]], (timed, plans)
    # The learned closed loop sharded: the head's parameters replicated, each device its block of maps.
    assert res["rollout/1"] == res["rollout/2"]
    assert any(res["rollout/1"][0])
