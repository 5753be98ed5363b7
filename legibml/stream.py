"""The predictor's stream protocol: JSON lines on stdin/stdout, or Zenoh key expressions.

Each request is one JSON object — ``{"t": s, "position": [...]}``,
``{"complete": id}``, ``{"reset": true[, "start": [...], "t": s]}`` or
``{"person": "new"}`` — and gets one reply: a belief
(:meth:`~legibml.predictor.Belief.to_json`), an acknowledgement with the
goals valid now, or ``{"error": "line N: ..."}`` (the predictor's state
unchanged). Every line gets its reply and the stream goes on, whatever the
line holds (:func:`handle`): numbers are JSON numbers only (not booleans or
strings) and finite. The belief about the person (β, and with several
models the belief over them, ``"models"`` in each belief) learns from every
``complete`` and lasts across reaches and ``reset``; ``{"person": "new"}``
forgets it. Every reply carries ``"version":``
:data:`STREAM_VERSION`. The JSON Schema is ``legibml/schemas/predictor.schema.json``.

Over Zenoh (the transport ROS 2 uses through rmw_zenoh) a predictor named
``NAME`` (one key chunk: :func:`check_name`) subscribes to
``legibml/NAME/observation`` and publishes each reply on
``legibml/NAME/belief``. By default it listens on
``tcp/127.0.0.1:7447`` only, with multicast scouting off, so nothing leaves
the machine unless other endpoints are given.
"""

from __future__ import annotations

import json
import math
import re
import threading
from collections.abc import Iterable, Sequence
from typing import IO, Any

from legibml.adaptation import AdaptivePredictor
from legibml.errors import ConfigError
from legibml.predictor import GoalPredictor

#: Version of the stream's messages.
STREAM_VERSION = 1

#: Where a Zenoh predictor listens by default: this machine only.
DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)


#: Characters of a request's value or of an error's text that a reply echoes at most.
ECHO_LIMIT = 200

#: A predictor's NAME: one Zenoh key chunk of letters, digits, ``_``, ``-`` and ``.``.
_NAME = re.compile(r"[A-Za-z0-9_.-]+")


def check_name(name: str, option: str = "--name") -> str:
    """``name`` if it is a predictor's NAME: one key chunk of the expressions ``legibml/NAME/...``.

    Raises:
        ConfigError: It is empty or holds another character (``/``, a wildcard ``*``, ``$``, ``?``, ``#``,
            a space: it would be several chunks, match other predictors' keys, or be no key at all).
    """
    if not _NAME.fullmatch(name):
        raise ConfigError("<command line>", option, f"expected a name of letters, digits, '_', '-' and '.', got "
                          f"{_cut(repr(name))}")
    return name


def _cut(text: str) -> str:
    """``text``, cut to :data:`ECHO_LIMIT` characters (marked with ``...``)."""
    return text if len(text) <= ECHO_LIMIT else text[:ECHO_LIMIT] + "..."


def _number(value: Any, field: str) -> float:
    """A JSON number as a finite float; booleans, strings and huge integers are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{field}: expected a number, got {_cut(json.dumps(value))}")
    try:
        number = float(value)
    except OverflowError:
        raise ValueError(f"{field}: expected a finite number, got an integer too large for a float") from None
    if not math.isfinite(number):
        raise ValueError(f"{field}: expected a finite number, got {number}")
    return number


def _point(value: Any, field: str) -> list[float]:
    """A JSON array of numbers as floats (:func:`_number` each)."""
    if not isinstance(value, list):
        raise ValueError(f"{field}: expected an array of numbers, got {_cut(json.dumps(value))}")
    return [_number(v, f"{field}[{i}]") for i, v in enumerate(value)]


def _reply(predictor: GoalPredictor | AdaptivePredictor, message: Any) -> dict[str, Any]:
    """The reply to one parsed request (``ValueError`` for a malformed one)."""
    if not isinstance(message, dict):
        raise ValueError("expected a JSON object")
    if "reset" in message:
        if message["reset"] is not True:
            raise ValueError(f"reset: expected true, got {_cut(json.dumps(message['reset']))}")
        start = None if message.get("start") is None else _point(message["start"], "start")
        t = None if message.get("t") is None else _number(message["t"], "t")
        predictor.reset(start, t)
        return {"reset": True, "goals": list(predictor.goals)}
    if "person" in message:
        if message["person"] != "new":
            raise ValueError(f'expected {{"person": "new"}}, got {{"person": {_cut(json.dumps(message["person"]))}}}')
        predictor.new_person()
        return {"person": "new", "goals": list(predictor.goals)}
    if "complete" in message:
        goal = message["complete"]
        if not isinstance(goal, str):
            raise ValueError(f"complete: expected a goal id (a string), got {_cut(json.dumps(goal))}")
        predictor.complete(goal)
        return {"completed": goal, "goals": list(predictor.goals)}
    if "t" in message and "position" in message:
        return predictor.update(_number(message["t"], "t"), _point(message["position"], "position")).to_json()
    raise ValueError('expected {"t", "position"}, {"complete": id}, {"reset": true} or {"person": "new"}')


def handle(predictor: GoalPredictor | AdaptivePredictor, text: str | bytes, number: int) -> dict[str, Any]:
    """The reply to one request line (numbered ``number`` in errors): a reply for any content.

    A line that is not UTF-8, not JSON (also nested too deep to parse), or
    not a request of the schema, and a request the predictor refuses, get an
    error reply (the predictor's state unchanged); so does a failure of the
    predictor itself, naming its exception's class. Errors and echoed values
    are cut to :data:`ECHO_LIMIT` characters.
    """
    try:
        if isinstance(text, bytes):
            text = text.decode("utf-8")
        reply = _reply(predictor, json.loads(text))
    except UnicodeDecodeError as exc:
        reply = {"error": f"line {number}: not UTF-8 ({exc.reason} at byte {exc.start})"}
    except RecursionError:
        reply = {"error": f"line {number}: JSON nested too deep to read"}
    except (ValueError, TypeError, OverflowError) as exc:  # (a JSONDecodeError is a ValueError)
        reply = {"error": f"line {number}: {_cut(str(exc))}"}
    except Exception as exc:  # a failure of the predictor: answered, and named, as it is no request's fault
        reply = {"error": f"line {number}: the predictor failed ({type(exc).__name__}: {_cut(str(exc))})"}
    reply["version"] = STREAM_VERSION
    return reply


def run_lines(predictor: GoalPredictor | AdaptivePredictor, source: Iterable[str | bytes], sink: IO[str]) -> None:
    """Answer every non-empty line of ``source`` on ``sink``, one JSON line each, flushed.

    ``source`` may yield bytes (e.g. ``sys.stdin.buffer``): each line is then
    decoded by itself, so a line that is not UTF-8 gets an error reply and
    the stream goes on.
    """
    for number, line in enumerate(source, 1):
        if line.strip():
            sink.write(json.dumps(handle(predictor, line, number)) + "\n")
            sink.flush()


def zenoh_config(listen: Sequence[str] = DEFAULT_LISTEN, connect: Sequence[str] = ()) -> Any:
    """A peer-mode Zenoh config on the given endpoints, multicast and gossip scouting off.

    Raises:
        ConfigError: An endpoint is malformed (naming ``--listen`` or ``--connect``).
    """
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    for option, key, endpoints in (("--listen", "listen/endpoints", listen), ("--connect", "connect/endpoints", connect)):
        try:
            config.insert_json5(key, json.dumps(list(endpoints)))
        except zenoh.ZError as exc:
            raise ConfigError("<command line>", option, f"not a Zenoh endpoint: {', '.join(endpoints)} "
                              f"({str(exc).split(' at /')[0]})") from None
    return config


def open_session(config: Any) -> Any:
    """``zenoh.open(config)``, a failure (e.g. an endpoint's port taken) as a :class:`ConfigError`."""
    import zenoh

    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise ConfigError("<command line>", "--listen", f"cannot open a Zenoh session ({str(exc).split(' at /')[0]})") from None


def serve(predictor: GoalPredictor | AdaptivePredictor, name: str, stop: threading.Event, listen: Sequence[str] = DEFAULT_LISTEN,
          connect: Sequence[str] = (), ready: threading.Event | None = None) -> int:
    """Answer observations on ``legibml/NAME/observation`` on ``legibml/NAME/belief`` until ``stop`` is set.

    Returns:
        The number of requests answered.

    Raises:
        ConfigError: ``name`` is not one key chunk (:func:`check_name`), or an endpoint is malformed.
    """
    check_name(name)
    lock = threading.Lock()
    count = [0]
    with open_session(zenoh_config(listen, connect)) as session:
        publisher = session.declare_publisher(f"legibml/{name}/belief")

        def on_sample(sample: Any) -> None:
            with lock:  # Zenoh calls back from its own threads; the predictor is not thread-safe
                count[0] += 1
                reply = handle(predictor, sample.payload.to_bytes(), count[0])
                publisher.put(json.dumps(reply))

        session.declare_subscriber(f"legibml/{name}/observation", on_sample)
        if ready is not None:
            ready.set()
        stop.wait()
    return count[0]
