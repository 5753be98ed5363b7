"""The predictor's stream protocol: JSON lines on stdin/stdout, or Zenoh key expressions.

Each request is one JSON object — ``{"t": s, "position": [...]}``,
``{"complete": id}``, ``{"reset": true[, "start": [...], "t": s]}`` or
``{"person": "new"}`` — and gets one reply: a belief
(:meth:`~legibml.predictor.Belief.to_json`), an acknowledgement with the
goals valid now, or ``{"error": "line N: ..."}`` (the predictor's state
unchanged). The belief about the person (β, and with several models the
belief over them, ``"models"`` in each belief) learns from every
``complete`` and lasts across reaches and ``reset``; ``{"person": "new"}``
forgets it. Every reply carries ``"version":``
:data:`STREAM_VERSION`. The JSON Schema is ``legibml/schemas/predictor.schema.json``.

Over Zenoh (the transport ROS 2 uses through rmw_zenoh) a predictor named
``NAME`` subscribes to ``legibml/NAME/observation`` and publishes each
reply on ``legibml/NAME/belief``. By default it listens on
``tcp/127.0.0.1:7447`` only, with multicast scouting off, so nothing leaves
the machine unless other endpoints are given.
"""

from __future__ import annotations

import json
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


def handle(predictor: GoalPredictor | AdaptivePredictor, text: str, number: int) -> dict[str, Any]:
    """The reply to one request line (numbered ``number`` in errors)."""
    try:
        message = json.loads(text)
        if not isinstance(message, dict):
            raise ValueError("expected a JSON object")
        if message.get("reset"):
            predictor.reset(message.get("start"), message.get("t"))
            reply: dict[str, Any] = {"reset": True, "goals": list(predictor.goals)}
        elif "person" in message:
            if message["person"] != "new":
                raise ValueError(f'expected {{"person": "new"}}, got {{"person": {json.dumps(message["person"])}}}')
            predictor.new_person()
            reply = {"person": "new", "goals": list(predictor.goals)}
        elif "complete" in message:
            predictor.complete(str(message["complete"]))
            reply = {"completed": message["complete"], "goals": list(predictor.goals)}
        elif "t" in message and "position" in message:
            reply = predictor.update(float(message["t"]), message["position"]).to_json()
        else:
            raise ValueError('expected {"t", "position"}, {"complete": id}, {"reset": true} or {"person": "new"}')
    except (ValueError, TypeError) as exc:
        reply = {"error": f"line {number}: {exc}"}
    reply["version"] = STREAM_VERSION
    return reply


def run_lines(predictor: GoalPredictor | AdaptivePredictor, source: Iterable[str], sink: IO[str]) -> None:
    """Answer every non-empty line of ``source`` on ``sink``, one JSON line each, flushed."""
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
    """
    lock = threading.Lock()
    count = [0]
    with open_session(zenoh_config(listen, connect)) as session:
        publisher = session.declare_publisher(f"legibml/{name}/belief")

        def on_sample(sample: Any) -> None:
            with lock:  # Zenoh calls back from its own threads; the predictor is not thread-safe
                count[0] += 1
                reply = handle(predictor, sample.payload.to_string(), count[0])
                publisher.put(json.dumps(reply))

        session.declare_subscriber(f"legibml/{name}/observation", on_sample)
        if ready is not None:
            ready.set()
        stop.wait()
    return count[0]
