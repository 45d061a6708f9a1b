"""One error type for bad input, rendered as a single line naming file and field."""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import sys
import threading
from typing import Callable


class InputError(ValueError):
    """Bad user input: a malformed file, a missing or wrong field, an impossible instance.

    Command-line entry points wrap ``main`` in :func:`cli_main`, which prints ``str(err)``
    as one line and returns exit status 2.
    """

    def __init__(self, source: str | None, field: str | None, message: str):
        self.source = source
        self.field = field
        self.message = message
        parts = [p for p in (source, field) if p]
        super().__init__(": ".join(parts + [message]))


def report_input_error(err: BaseException) -> int:
    """Print ``error: <err>`` as one line on stderr and return the CLIs' input-error status, 2."""
    print("error: " + " ".join(str(err).split()), file=sys.stderr)
    return 2


INTERRUPTED = 130  # exit status after Ctrl-C, as a shell reports it (128 + SIGINT)


_interrupted = [False]  # set by the handler cli_main installs; read by check_interrupt


def _on_sigint(signum, frame) -> None:
    _interrupted[0] = True
    raise KeyboardInterrupt


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if Ctrl-C came during this command and was swallowed.

    Python runs a signal's handler wherever the interpreter is, a garbage-collection
    callback included, and an exception raised there is printed and dropped ("Exception
    ignored in ..."). Long loops (the planner's chunks) call this so that such a Ctrl-C
    still ends the command. Outside :func:`cli_main` it does nothing.
    """
    if _interrupted[0]:
        raise KeyboardInterrupt


@contextlib.contextmanager
def _sigint_noted():
    """For the block: Ctrl-C raises KeyboardInterrupt as usual and is also noted (check_interrupt);
    where Python drops it (a gc callback), it drops it silently.

    Left alone where SIGINT is not Python's default (ignored, as in a background job, or
    handled by the caller) and outside the main thread.
    """
    _interrupted[0] = False
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    previous_hook = sys.unraisablehook

    def quiet(unraisable) -> None:  # the dropped Ctrl-C is noted: no "Exception ignored ... Traceback" for it
        if not (isinstance(unraisable.exc_value, KeyboardInterrupt) and _interrupted[0]):
            previous_hook(unraisable)

    signal.signal(signal.SIGINT, _on_sigint)
    sys.unraisablehook = quiet
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.unraisablehook = previous_hook
        _interrupted[0] = False


def cli_main(*extra: type[BaseException]) -> Callable[[Callable[..., int]], Callable[..., int]]:
    """Decorate a CLI's ``main(argv)``: an :class:`InputError` (or one of ``extra``) raised
    anywhere inside becomes one line ``error: ...`` on stderr and exit status 2; Ctrl-C
    becomes the line ``interrupted`` and status 130, without a traceback (run as a program,
    the process then ends at once: :func:`exit_now`). Before ``main``
    runs, JAX's persistent compilation cache is configured from the environment
    (:mod:`ldh_jax.core.compile_cache`), so every command reuses the shapes compiled before."""

    def wrap(main: Callable[..., int]) -> Callable[..., int]:
        @functools.wraps(main)
        def run(*args, **kwargs) -> int:
            from ldh_jax.core import compile_cache

            try:
                with _sigint_noted():
                    compile_cache.configure()
                    status = main(*args, **kwargs)
            except (InputError, *extra) as err:
                return report_input_error(err)
            except KeyboardInterrupt:
                print("interrupted", file=sys.stderr)
                status = INTERRUPTED
            if status == INTERRUPTED and main.__module__ == "__main__":
                exit_now(status)
            return status

        setattr(run, cli_main.MARK, True)
        return run

    return wrap


cli_main.MARK = "__ldh_jax_cli_main__"  # set on every wrapped main (tests/test_cli_help.py checks it)


def exit_now(status: int) -> None:
    """End the program with ``status`` once the exit handlers have run, skipping the interpreter's
    teardown of its objects.

    After Ctrl-C landed inside a JAX compilation, the teardown crashed (seen: a segmentation
    fault with no Python frame, after the command had printed its last line, so exit 139
    instead of 130). Every file is whole by then (writes are atomic and held against
    Ctrl-C), so nothing is lost by not tearing down.
    """
    import atexit

    atexit._run_exitfuncs()  # multiprocessing pools, logging, Orbax: what a normal exit runs
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


def check_finite(values, source: str | None, field: str) -> None:
    """Raise InputError when any value is NaN or infinite."""
    import numpy as np

    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise InputError(source, field, "contains NaN or inf")
