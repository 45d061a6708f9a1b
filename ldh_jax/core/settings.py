"""One guard for every resumable output folder: the settings that decide what it holds.

A folder's results are only comparable with each other when they were made with the same
settings. :func:`guard_settings` records them in ``FOLDER/settings.json`` on first use and
refuses a rerun that changes one, naming the file and the setting, so that a resumed run can
never mix results of two configurations. Nested settings compare as dotted keys
(``data.placement``).
"""

from __future__ import annotations

import json
import os
from typing import Callable, Mapping, Optional

from ldh_jax.core.errors import InputError
from ldh_jax.core.fileio import atomic_write_text

SETTINGS_FILE = "settings.json"


def flat(settings: Mapping, prefix: str = "") -> dict:
    """Nested settings as one level of dotted keys (``data.placement``), so a refusal names the field."""
    out = {}
    for k, v in settings.items():
        if isinstance(v, Mapping):
            out.update(flat(v, f"{prefix}{k}."))
        else:
            out[prefix + str(k)] = v
    return out


def guard_settings(folder: str | os.PathLike, settings: Mapping, what: str = "results", *,
                   older: Optional[Mapping] = None, fixed: Callable[[dict], dict] = dict) -> None:
    """Record ``settings`` in ``folder/settings.json`` on first use; raise :class:`InputError` on a rerun
    whose settings differ (it would mix results).

    ``fixed`` picks the settings that may not change (default: all; a dataset may grow its map
    count). ``older``: the value a setting takes in a folder whose file lacks it (written before the
    setting existed), usually what the code did then.
    """
    path = os.path.join(folder, SETTINGS_FILE)
    want = flat(fixed(dict(settings)))
    if not os.path.exists(path):
        os.makedirs(folder, exist_ok=True)
        atomic_write_text(path, json.dumps(dict(settings), indent=1) + "\n")
        return
    try:
        with open(path) as fh:
            recorded = json.load(fh)
    except (OSError, ValueError):
        raise InputError(path, None, "unreadable settings file; use another --out") from None
    have = {**flat(fixed(dict(older or {}))), **flat(fixed(recorded))}
    for key in sorted(set(have) | set(want)):
        if have.get(key) != want.get(key):
            raise InputError(path, key, f"this folder holds {what} made with {key}={have.get(key)!r}, not "
                                        f"{want.get(key)!r}; use another --out")
