"""``python -m legibml`` and the ``legibml`` command.

Ctrl-C while the command line (:mod:`legibml.cli`) is imported, as while a
command of it imports torch (seconds), is held until the import ends (an
interrupt inside torch's compiled import code would abort the process),
then exits with status 130 and one line, as it does later.
"""

import sys

from legibml.interrupts import interrupts_held


def run() -> int:
    """Import the command line and run it; returns the exit status."""
    try:
        with interrupts_held():
            from legibml.cli import main
    except KeyboardInterrupt:
        print("legibml: interrupted", file=sys.stderr)
        return 130
    return main()


if __name__ == "__main__":
    raise SystemExit(run())
