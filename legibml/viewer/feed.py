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
* ``error`` — the last error reply, or what was wrong with the last line that
  is not a reply of the schema (not UTF-8 or JSON, or a field of another
  type), or ``None``;
* ``ended`` — whether the stream has ended.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from legibml.stream import ECHO_LIMIT, check_name, open_session, zenoh_config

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

    def push(self, text: str | bytes) -> None:
        """Take one reply line of the predictor; a line that is not a well-formed reply is kept as the error."""
        try:
            reply = _parsed(text)
        except ValueError as exc:
            reply = {"error": str(exc)}
        with self._lock:
            self._seq += 1
            if "error" in reply:
                self._error = reply["error"]
            elif "probabilities" in reply:
                self._belief = {key: reply.get(key) for key in _BELIEF_KEYS}
            elif "goals" in reply:
                if "completed" in reply:
                    self._done.append(reply["completed"])
                self._goals = reply["goals"]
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


def _parsed(text: str | bytes) -> dict[str, Any]:
    """A reply line as a dict whose fields the snapshot takes have the schema's types.

    Raises:
        ValueError: The line is not UTF-8, not a JSON object, or a field the snapshot takes has another type
            (naming the line, cut to 80 characters).
    """
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError(f"not a UTF-8 line: {text.strip()[:80]!r}") from None
    shown = repr(text.strip()[:80])
    try:
        reply = json.loads(text)
    except (ValueError, RecursionError):  # (not JSON, or nested too deep)
        raise ValueError(f"not a JSON line: {shown}") from None
    if not isinstance(reply, dict):
        raise ValueError(f"not a JSON object: {shown}")
    if "error" in reply:
        return {"error": str(reply["error"])[:ECHO_LIMIT]}
    if "probabilities" in reply:
        probabilities = reply["probabilities"]
        if not (isinstance(probabilities, dict) and all(_is_number(p) for p in probabilities.values())
                and _is_number(reply.get("t")) and _is_number(reply.get("confidence"))
                and all(isinstance(reply.get(key), (str, type(None))) for key in ("most_likely", "committed"))):
            raise ValueError(f"not a belief of the schema: {shown}")
    elif "goals" in reply:
        goals = reply["goals"]
        if not (isinstance(goals, list) and all(isinstance(g, str) for g in goals)
                and isinstance(reply.get("completed", ""), str)):
            raise ValueError(f"not an acknowledgement of the schema: {shown}")
    return reply


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def read_lines(feed: LiveFeed, source: Iterable[str | bytes]) -> None:
    """Push every non-empty line of ``source`` (e.g. stdin, as text or bytes) to ``feed``, then end it."""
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
        ConfigError: ``name`` is not one key chunk (:func:`~legibml.stream.check_name`), or an endpoint is
            malformed.
    """
    check_name(name)
    with open_session(zenoh_config(listen, connect)) as session:
        session.declare_subscriber(f"legibml/{name}/belief", lambda sample: feed.push(sample.payload.to_bytes()))
        yield
