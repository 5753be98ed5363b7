"""The package's compiled loops (numba): one cache, keyed on all their sources, and a line when they compile.

Every compiled function of legibml is made by :func:`njit`, numba's
``njit(cache=True)``. numba keeps each one's machine code in a cache folder
(``__pycache__`` beside the module, or under ``$NUMBA_CACHE_DIR``) and checks
it against that module's own source only; but a loop that calls or inlines
another module's compiled function (:func:`legibml.human.kernel.row_cost`
in the optimiser, the tracker, the cost-to-go tables and the expansions), or
reads another module's constants (:mod:`legibml.human.features`), would keep
the older code after that module changes. So the caches are keyed on the
:data:`SOURCES` together: a stamp in each cache folder holds their digest
(:func:`sources_digest`), and where it differs :func:`refresh` deletes the
folder's cached loops before the first of them loads (:func:`njit` calls it
once per folder and process).

Compiling them all takes minutes on 2 cores, once: the first compile of a
process prints :data:`MESSAGE` to stderr, and :func:`compiled_here` tells
whether one ran (a search then compiles the rest before its progress bar).
Processes that need the same loop at once (the test suite's workers, the
workers of ``legibml compile``, two commands started together) compile it
once: each function's compile holds a lock file beside its cache
(:func:`compile_lock`), and a process that waited for it loads what the
other one cached.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numba
from numba.core import event as numba_event

from legibml.atomic import write_text_atomically

try:
    import fcntl
except ImportError:  # not POSIX: processes that need one loop at once each compile it
    fcntl = None  # type: ignore[assignment]

#: The package's sources the compiled loops are built from, relative to it: every module with compiled
#: functions, and :mod:`legibml.human.features`, whose constants they read (``tests/test_compiled.py`` checks
#: that no other module's names reach a compiled function).
SOURCES = (
    "geometry.py",
    "predictor.py",
    "human/cost_to_go.py",
    "human/distribution.py",
    "human/expansion.py",
    "human/features.py",
    "human/kernel.py",
    "human/optimiser.py",
    "human/shortest_path.py",
    "human/tracker.py",
    "human/visibility.py",
    "legibility/posterior.py",
    "scene/batch.py",
)

#: The file in each cache folder that holds the digest of :data:`SOURCES` its loops were compiled from.
STAMP = "legibml-sources.sha256"

#: What the first compile of a process prints to stderr.
MESSAGE = ("legibml: compiling numba loops once, 1-3 minutes on 2 cores (cached for later runs; "
           "`legibml compile` compiles every shipped job's ahead)")

_PACKAGE = Path(__file__).resolve().parent
_refreshed: set[Path] = set()  # the cache folders checked in this process
_compiles = 0  # legibml functions (signatures) compiled in this process
_quiet = False  # whether the first compile's line is left out
_held: set[Path] = set()  # the compile locks this process holds


def sources_digest() -> str:
    """The SHA-256 of :data:`SOURCES`' contents, in their order."""
    digest = hashlib.sha256()
    for name in SOURCES:
        digest.update(name.encode() + b"\0" + (_PACKAGE / name).read_bytes() + b"\0")
    return digest.hexdigest()


@functools.cache
def _digest() -> str:
    """:func:`sources_digest`, once per process."""
    return sources_digest()


def refresh(folder: Path, digest: str) -> None:
    """Delete the cached loops (``*.nbi``, ``*.nbc``) in ``folder`` unless its stamp holds ``digest``; then stamp it.

    A folder that cannot be written is left as it is (numba caches nothing there).

    Args:
        folder: The cache folder of legibml's compiled modules in one package folder (numba keeps a folder's
            modules, and only theirs, together).
        digest: :func:`sources_digest`.
    """
    stamp = folder / STAMP
    try:
        if stamp.read_text(encoding="utf-8") == digest:
            return
    except OSError:
        pass  # no stamp: the cached loops, if any, are of unknown sources
    try:
        for pattern in ("*.nbi", "*.nbc"):
            for path in folder.glob(pattern):
                path.unlink(missing_ok=True)
        write_text_atomically(stamp, digest)
    except OSError:
        pass


@contextlib.contextmanager
def compile_lock(path: Path) -> Iterator[None]:
    """Hold the lock file ``path`` (an exclusive ``flock``, waiting while another process holds it).

    Re-entrant within a process; the operating system releases it if the
    process dies. Where the file cannot be opened (a read-only cache
    folder) or the system has no ``fcntl``, nothing is locked.

    Args:
        path: The lock file, created if absent (and left for the next compile).
    """
    if path in _held or fcntl is None:
        yield
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path, "a+b")  # held across the yield
    except OSError:
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        _held.add(path)
        try:
            yield
        finally:
            _held.discard(path)
            fcntl.flock(handle, fcntl.LOCK_UN)


def njit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(cache=True, **options)``, its cache folder refreshed (:func:`refresh`) first, and each of its
    compiles (a signature not yet loaded in this process) under its :func:`compile_lock`.

    numba's compile loads a signature from the cache when it is there, so a
    process that waited for another's compile loads its result.

    Args:
        options: numba's options (``parallel``, ``inline``, ...).
    """
    def decorate(function: Callable[..., Any]) -> Any:
        dispatcher = numba.njit(cache=True, **options)(function)
        folder = Path(dispatcher.stats.cache_path)
        if folder not in _refreshed:
            _refreshed.add(folder)
            refresh(folder, _digest())
        lock = folder / f"{function.__module__}.{function.__qualname__}.lock"
        compile_signature = dispatcher.compile

        def compile(signature: Any) -> Any:
            with compile_lock(lock):
                return compile_signature(signature)

        dispatcher.compile = compile
        return dispatcher

    return decorate


def compiled_here() -> bool:
    """Whether a legibml loop compiled in this process (the cache was cold, or lacked its signature)."""
    return _compiles > 0


def compile_count() -> int:
    """How many legibml functions (one per signature, callees included) compiled in this process."""
    return _compiles


def quiet() -> None:
    """Leave out :data:`MESSAGE` in this process (a worker of :func:`legibml.compilation.compile_all`, whose
    parent says what it compiles)."""
    global _quiet
    _quiet = True


class _Announce(numba_event.Listener):
    """Prints :data:`MESSAGE` when the first legibml function of the process starts compiling."""

    def on_start(self, event: Any) -> None:
        global _compiles
        if event.data["dispatcher"].py_func.__module__.startswith("legibml."):
            if not _compiles and not _quiet:
                print(MESSAGE, file=sys.stderr, flush=True)
            _compiles += 1

    def on_end(self, event: Any) -> None:
        """Nothing: the line is printed as compiling starts."""


numba_event.register("numba:compile", _Announce())
