"""cli_main: one-line errors, Ctrl-C as status 130, and a Ctrl-C that Python swallowed still counted."""

from __future__ import annotations

import gc
import signal

from ldh_jax.core.errors import INTERRUPTED, InputError, check_interrupt, cli_main


def test_bad_input_is_one_line_and_status_2(capsys):
    @cli_main()
    def main(argv=None) -> int:
        raise InputError("maps/a.yaml", "robots[0].start", "contains NaN or inf")

    assert main() == 2
    assert capsys.readouterr().err == "error: maps/a.yaml: robots[0].start: contains NaN or inf\n"


def test_a_ctrl_c_swallowed_by_a_gc_callback_still_ends_the_command(capsys):
    """Python drops an exception raised in a gc callback ("Exception ignored in ..."): a SIGINT
    that lands there must still stop the command at its next check_interrupt."""
    reached = []

    def callback(phase, info):
        if phase == "start" and not reached:
            reached.append(phase)
            signal.raise_signal(signal.SIGINT)  # the handler's KeyboardInterrupt is dropped here

    @cli_main()
    def main(argv=None) -> int:
        gc.callbacks.append(callback)
        try:
            gc.collect()
        finally:
            gc.callbacks.remove(callback)
        assert reached  # the interrupt was delivered, and swallowed
        check_interrupt()  # e.g. the planner's next chunk
        return 0

    assert main() == INTERRUPTED
    err = capsys.readouterr().err
    assert err.splitlines()[-1] == "interrupted"
    assert "Exception ignored" not in err and "Traceback" not in err  # the dropped interrupt is not reported
    check_interrupt()  # the note ends with the command: nothing is left for the next one
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
