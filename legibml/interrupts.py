"""Ctrl-C held while a block runs: the block completes, then the interrupt is raised.

An interrupt that arrives inside torch's compiled import code aborts the
process instead of raising :class:`KeyboardInterrupt`; the command line
therefore imports itself and torch inside :func:`interrupts_held`, and
reports an interrupt once the import is done. Standard library only: it
runs before anything heavy is imported.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def interrupts_held() -> Iterator[None]:
    """Hold SIGINT until the block ends, then raise :class:`KeyboardInterrupt` if one came.

    Outside the main thread (where no signal handler can be set) the block runs as it is.

    Raises:
        KeyboardInterrupt: Ctrl-C came during the block (raised after it ended).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    interrupted: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: interrupted.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if interrupted:
        raise KeyboardInterrupt
