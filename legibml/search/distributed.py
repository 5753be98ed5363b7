"""Evaluating a search's batches on a Dask cluster.

A :class:`DaskEvaluator` splits each batch of solutions into contiguous
pieces, evaluates them on the workers of a ``distributed`` cluster — a
:class:`~distributed.LocalCluster` it starts, or an existing cluster it joins
by its scheduler's address — and concatenates the results in order. The
workers receive the problem's definition once (scene, model, encoding,
measures); replaying a checkpoint's record stays in the search's process.

A layout's results do not depend on the layouts it is computed with in
the cases measured: random layouts of both shipped jobs, with the
shortest-path and the learned models, score the same alone, in pieces and
in one batch, bit for bit. The learned optimiser solves each row on its
own (its preconditioner factorised per row) from a start that depends on
its layout alone (tested). What could still differ is the last bit of a
tensor reduction over lists padded to a batch's fullest layout, which a
learned optimiser that has not converged could carry further; with
:attr:`LayoutProblem.chunk_size` set (``[distributed] chunk_size``), the
evaluator sends exactly the pieces that :meth:`LayoutProblem.compute`
computes in process, which makes the archive the serial one bit for bit
whatever the model. On one machine the in-process batched evaluation
is the fast path: a cluster pays for transport and scheduling, and pays
off when its workers are on several machines.
"""

from __future__ import annotations

import signal
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from threading import current_thread, main_thread

import numpy as np
import torch
from distributed import Client, LocalCluster
from distributed.comm import parse_address
from distributed.comm.addressing import parse_host_port

from legibml.search.problem import LayoutProblem


def _evaluate_chunk(problem: LayoutProblem, solutions: np.ndarray, jacobian: bool) -> dict[str, np.ndarray]:
    """Runs on a worker: :meth:`LayoutProblem.compute` of one chunk ``(b, n)``, on one torch thread."""
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)  # the cluster's workers are the parallelism; torch's threads would oversubscribe
    return problem.compute(solutions, jacobian)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while worker processes start, so that they inherit it and a Ctrl-C reaches the search alone.

    The search turns SIGINT into a checkpoint and a stop after the current
    batch (:func:`legibml.search.run_search`); a terminal sends it to the
    workers too, which would otherwise die mid-batch.
    """
    if current_thread() is not main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _join(address: str, timeout: float) -> Client:
    """A client of the scheduler at ``address`` with at least one worker.

    A TCP address is tried with a plain socket first: a ``Client`` that
    fails to connect would print a traceback when it is collected later.

    Raises:
        ConnectionError: A malformed address, no scheduler there within
            ``timeout`` seconds, or no worker within another ``timeout``.
    """
    try:
        scheme, location = parse_address(address)
        if scheme in ("tcp", "tls"):
            host, port = parse_host_port(location)
            with socket.create_connection((host, port), timeout=timeout):
                pass
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, ValueError, TypeError) as exc:
        raise ConnectionError(f"cannot reach a Dask scheduler at {address!r} within {timeout:g} s ({exc})") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (TimeoutError, OSError):
        client.close()
        raise ConnectionError(f"the Dask scheduler at {address!r} has no workers (none joined within "
                              f"{timeout:g} s)") from None
    return client


class DaskEvaluator:
    """Evaluates a :class:`LayoutProblem`'s batches on a Dask cluster; set it as the problem's ``evaluator``.

    Args:
        problem: The problem; its definition goes to every worker once.
        workers: Worker processes of the :class:`~distributed.LocalCluster`
            started when ``scheduler_address`` is ``None`` (one thread each).
        scheduler_address: An existing cluster's scheduler, e.g.
            ``"tcp://10.0.0.5:8786"``, to join instead of starting one;
            closing the evaluator leaves that cluster running.
        connect_timeout: Seconds to wait for that scheduler.

    Attributes:
        client: The ``distributed`` client.
        chunk_size: Layouts per task: the problem's ``chunk_size``.
        threads: Worker threads of the cluster; without a ``chunk_size``
            a batch is split into this many even pieces.

    Raises:
        ConnectionError: The scheduler cannot be reached in time, or no
            worker joins it in that time.
    """

    def __init__(
        self,
        problem: LayoutProblem,
        workers: int = 2,
        scheduler_address: str | None = None,
        connect_timeout: float = 10.0,
    ) -> None:
        self._cluster: LocalCluster | None = None
        if scheduler_address is None:
            with _sigint_ignored():
                # No dashboard; its HTTP server (health checks) on a free local port.
                self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                             dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False})
            self.client = Client(self._cluster, set_as_default=False)
        else:
            self.client = _join(scheduler_address, connect_timeout)
        try:
            self.chunk_size = problem.chunk_size
            self._pieces = problem.pieces
            self.threads = max(1, sum(self.client.nthreads().values()))
            self._problem = self.client.scatter(problem.definition(), broadcast=True, hash=False)
        except BaseException:
            self.close()
            raise

    def __call__(self, solutions: np.ndarray, jacobian: bool) -> dict[str, np.ndarray]:
        """What :meth:`LayoutProblem.compute` returns for ``solutions`` ``(B, n)``, computed chunk by chunk."""
        solutions = np.asarray(solutions, dtype=np.float64)
        if self.chunk_size is None:
            parts = np.array_split(solutions, max(1, min(self.threads, len(solutions))))
        else:  # the problem's own pieces: what a serial search computes
            parts = self._pieces(solutions)
        futures = [self.client.submit(_evaluate_chunk, self._problem, part, jacobian, pure=False) for part in parts]
        results = self.client.gather(futures)
        return {key: np.concatenate([r[key] for r in results]) for key in results[0]}

    def close(self) -> None:
        """Disconnect, and shut down the cluster if this evaluator started it."""
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> DaskEvaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
