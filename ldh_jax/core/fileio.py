"""Atomic file writes: every JSON, CSV, YAML, PNG and npz the project writes goes through here.

Each helper writes a temporary file next to the target (same folder, so the same file
system) and renames it over the target with :func:`os.replace`, which is atomic on POSIX.
A reader therefore sees the old file or the new one, never half of one, and an interrupt
(Ctrl-C, a crash, a killed job) leaves no partial target. The temporary file is removed
when the write fails or is interrupted, so none is left behind either.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import signal
import threading
from typing import Any, Callable, Iterable, Mapping, Sequence

TMP_MARK = ".tmp"  # temporary names are ``<target>.tmp<pid><ext>``


def temp_path(path: str | os.PathLike) -> str:
    """The temporary name for ``path``; keeps the extension, which savefig and numpy read."""
    path = os.fspath(path)
    return f"{path}{TMP_MARK}{os.getpid()}{os.path.splitext(path)[1]}"


def atomic_write_with(path: str | os.PathLike, write: Callable[[str], None], *, sync: bool = True) -> None:
    """Call ``write(tmp)`` to fill a temporary file, then rename it to ``path``.

    ``write`` gets the temporary file's name (which ends in ``path``'s extension). On any
    exception, KeyboardInterrupt included, the temporary file is removed and ``path`` is
    left as it was.
    """
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = temp_path(path)
    try:
        write(tmp)
        if sync:  # the data is on disk before the rename makes it visible
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


@contextlib.contextmanager
def deferred_interrupt():
    """Hold Ctrl-C (SIGINT) until the block ends, then deliver it.

    For a write that spans several files or threads (an Orbax checkpoint and the metrics
    line that names it), where an interrupt in the middle would leave them out of step.
    Outside the main thread, where signal handlers cannot be set, it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            signal.raise_signal(signal.SIGINT)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)

    atomic_write_with(path, write)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) via a temporary file and rename, so a crash never leaves half a file."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
    """``json.dumps(obj)`` plus a final newline. Serializes first, so a bad object writes nothing."""
    atomic_write_text(path, json.dumps(obj, indent=indent) + "\n")


def atomic_write_csv(path: str | os.PathLike, rows: Iterable[Mapping], fieldnames: Sequence[str]) -> None:
    """A CSV with a header row; keys of a row outside ``fieldnames`` are ignored."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fieldnames), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_text(path, buf.getvalue())


def atomic_save_figure(fig, path: str | os.PathLike, **savefig_kwargs) -> None:
    """``fig.savefig`` to a temporary file (same extension, so the same format), then rename."""
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, **savefig_kwargs))


def atomic_save_npz(path: str | os.PathLike, **arrays) -> None:
    """``np.savez_compressed`` (``path`` should end in ``.npz``), then rename."""
    import numpy as np

    atomic_write_with(path, lambda tmp: np.savez_compressed(tmp, **arrays))


def safe_load_yaml(stream) -> Any:
    """``yaml.safe_load`` through libyaml's parser when PyYAML was built with it (a 1k-robot
    instance parses 3x faster, a deeply nested one 30x), else PyYAML's own; the same values."""
    import yaml

    return yaml.load(stream, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def safe_dump_yaml(data: Any) -> str:
    """``yaml.safe_dump(data, sort_keys=False, default_flow_style=None)`` through libyaml's emitter when
    PyYAML was built with it: the same text (the representer, which spells each float, is PyYAML's in
    both), 3.5x faster on a 64-robot solution (3.8 MB: 2.1 s against 7.3 s)."""
    import yaml

    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    return yaml.dump(data, Dumper=dumper, sort_keys=False, default_flow_style=None)


def read_json(path: str | os.PathLike, what: str = "file") -> Any:
    """The JSON document at ``path``; a missing or malformed one is an InputError naming it (``what`` it is)."""
    from ldh_jax.core.errors import InputError

    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(os.fspath(path), None, f"missing or unreadable {what} ({type(err).__name__})") from None
