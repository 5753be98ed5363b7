"""Network helpers of the tests."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Sequence
from typing import Any


def free_port() -> int:
    """A loopback TCP port nothing listens on now (bound once by the system, then released)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def zenoh_round_trip(predictor: Any, name: str, payloads: Sequence[str | bytes]) -> tuple[list[dict], bool]:
    """Serve ``predictor`` over Zenoh as ``name`` on a free loopback port and publish each payload on
    ``legibml/NAME/observation`` once the route to the server is up, waiting for its reply on
    ``legibml/NAME/belief`` before the next (10 s at most in all).

    Returns:
        The replies, parsed, and whether the server thread ended once asked to stop.
    """
    import zenoh

    from legibml.stream import serve, zenoh_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stop, ready = threading.Event(), threading.Event()
    server = threading.Thread(target=serve, args=(predictor, name, stop, [endpoint]), kwargs={"ready": ready})
    server.start()
    replies: list[dict] = []
    try:
        assert ready.wait(10)
        with zenoh.open(zenoh_config(listen=[], connect=[endpoint])) as client:
            client.declare_subscriber(f"legibml/{name}/belief",
                                      lambda s: replies.append(json.loads(s.payload.to_string())))
            publisher = client.declare_publisher(f"legibml/{name}/observation")
            deadline = time.monotonic() + 10
            while not publisher.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.02)  # the route to the server's subscriber is set up
            for k, payload in enumerate(payloads):
                publisher.put(payload)
                while len(replies) <= k and time.monotonic() < deadline:
                    time.sleep(0.01)
    finally:
        stop.set()
        server.join(10)
    return replies, not server.is_alive()
