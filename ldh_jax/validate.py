"""Solution validator: ``python -m ldh_jax.validate INSTANCE SOLUTION``.

Prints a verdict with its figures, the reference validator's verdict and, if they differ,
the checks on which they disagree. It exits 0 when both find the plan valid (and it is
marked ``success: true``), 1 when either rejects it (naming robot, edge and reason) or it
is a partial plan, 2 when unreadable. The checks are :func:`ldh_jax.exact.validator.validate`'s.
"""

from __future__ import annotations

import argparse
import sys

from ldh_jax.core.errors import cli_main
from ldh_jax.exact.validator import validate_files


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ldh_jax.validate", description=__doc__.split("\n")[0])
    ap.add_argument("instance", help="instance file (db-CBS YAML)")
    ap.add_argument("solution", help="solution file")
    ap.add_argument("--all", action="store_true", help="list every problem found, not only the first")
    args = ap.parse_args(argv)
    report = validate_files(args.instance, args.solution)
    print(report.summary())
    print(f"reference validator (float64 NumPy): {report.reference.summary()}")
    if report.disagreements:
        print(f"validators disagree on: {report.disagreement_text()}")
    if args.all:
        for e in report.errors[1:]:
            print(f"  also: {e}")
    return 0 if report.valid and report.success_flag else 1


if __name__ == "__main__":
    sys.exit(main())
