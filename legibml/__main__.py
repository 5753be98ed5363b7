"""``python -m legibml`` and the ``legibml`` command.

Ctrl-C while the command line (:mod:`legibml.cli`) is imported, as while a
command of it imports torch (seconds), is held until the import ends (an
interrupt inside torch's compiled import code would abort the process),
then exits with status 130 and one line, as it does later.
"""

import signal
import sys


def run() -> int:
    """Import the command line and run it; returns the exit status."""
    interrupted: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: interrupted.append(signum))
    try:
        from legibml.cli import main
    finally:
        signal.signal(signal.SIGINT, previous)
    if interrupted:
        print("legibml: interrupted", file=sys.stderr)
        return 130
    return main()


if __name__ == "__main__":
    raise SystemExit(run())
