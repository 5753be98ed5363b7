"""The predictor's stream as the page sees it: the latest belief and the subtasks done so far.

A :class:`LiveFeed` reads the replies of ``legibml predict`` (one JSON
object per line, ``legibml/schemas/predictor.schema.json``), from stdin
(:func:`read_lines`) or from Zenoh (:func:`subscription`), and keeps a
snapshot the page polls:

* ``seq`` — a counter of the lines read, and one more once the stream ends
  (the snapshot changes only with it);
* ``belief`` — the last belief (``t``, ``probabilities``, ``most_likely``,
  ``confidence``, ``committed``), or ``None`` before the first and after a
  reset or a completed subtask;
* ``done`` — the subtasks completed so far, in order, from the
  acknowledgements of ``{"complete": id}``; ``goals`` — the goals valid
  now, from the last acknowledgement (``None`` before one);
* ``error`` — the last error reply or unreadable line, or ``None``;
* ``ended`` — whether the stream has ended.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from legibml.stream import open_session, zenoh_config

#: Where the viewer's Zenoh peer connects by default: a predictor served on this machine.
DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)

_BELIEF_KEYS = ("t", "probabilities", "most_likely", "confidence", "committed")


class LiveFeed:
    """The latest state of a predictor's stream; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._seq = 0
        self._belief: dict[str, Any] | None = None
        self._done: list[str] = []
        self._goals: list[str] | None = None
        self._error: str | None = None
        self._ended = False

    def push(self, text: str) -> None:
        """Take one reply line of the predictor."""
        try:
            reply = json.loads(text)
        except json.JSONDecodeError:
            reply = {"error": f"not a JSON line: {text.strip()[:80]!r}"}
        if not isinstance(reply, dict):
            reply = {"error": f"not a JSON object: {text.strip()[:80]!r}"}
        with self._lock:
            self._seq += 1
            if "error" in reply:
                self._error = str(reply["error"])
            elif "probabilities" in reply:
                self._belief = {key: reply.get(key) for key in _BELIEF_KEYS}
            elif "goals" in reply:
                if "completed" in reply:
                    self._done.append(str(reply["completed"]))
                self._goals = [str(goal) for goal in reply["goals"]]
                self._belief = None

    def end(self) -> None:
        """Mark the stream as ended."""
        with self._lock:
            self._seq += 1
            self._ended = True

    def snapshot(self) -> dict[str, Any]:
        """The current snapshot (keys in the module docstring)."""
        with self._lock:
            return {"seq": self._seq, "belief": self._belief, "done": list(self._done), "goals": self._goals,
                    "error": self._error, "ended": self._ended}


def read_lines(feed: LiveFeed, source: Iterable[str]) -> None:
    """Push every non-empty line of ``source`` (e.g. stdin) to ``feed``, then end it."""
    try:
        for line in source:
            if line.strip():
                feed.push(line)
    finally:
        feed.end()


@contextmanager
def subscription(feed: LiveFeed, name: str, connect: Sequence[str] = DEFAULT_CONNECT,
                 listen: Sequence[str] = ()) -> Iterator[None]:
    """Push every reply published on ``legibml/NAME/belief`` to ``feed`` while the context is open.

    The Zenoh peer keeps trying to connect until a predictor is there.

    Args:
        feed: Receives the replies.
        name: The predictor's NAME (``legibml predict --serve --name NAME``).
        connect: Zenoh endpoints to connect to (default: a predictor on this machine).
        listen: Zenoh endpoints to listen on (default none).

    Raises:
        ConfigError: An endpoint is malformed.
    """
    with open_session(zenoh_config(listen, connect)) as session:
        session.declare_subscriber(f"legibml/{name}/belief", lambda sample: feed.push(sample.payload.to_string()))
        yield
