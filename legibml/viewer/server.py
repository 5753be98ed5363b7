"""The viewer's HTTP server: the page, its vendored three.js, the scene's content and the live feed.

Routes (``GET`` only):

* ``/`` and the files under ``legibml/viewer/static/`` (the page,
  ``viewer.js``, three.js under ``vendor/``) — nothing outside that folder:
  a path with ``..`` or ``.`` segments (encoded or not), a backslash, a NUL
  or anything that resolves outside it is answered 404;
* ``/api/scene`` — :func:`~legibml.viewer.content.view_content`'s dict, with
  ``"live"``: whether a predictor feeds the page;
* ``/api/live`` — with a :class:`~legibml.viewer.feed.LiveFeed`, its current
  snapshot (the page polls it ten times a second); 404 without a feed.

It binds to ``127.0.0.1`` unless told otherwise, and speaks HTTPS when given a
certificate: browsers offer WebXR only to secure contexts, which on another
machine (a headset) means HTTPS; ``http://localhost`` counts as secure.
"""

from __future__ import annotations

import contextlib
import json
import ssl
import threading
from collections.abc import Callable, Iterable, Sequence
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, cast
from urllib.parse import unquote, urlsplit

from legibml.errors import ConfigError
from legibml.viewer.feed import DEFAULT_CONNECT, LiveFeed, read_lines, subscription

#: The page's folder: the only files served.
STATIC = Path(__file__).resolve().parent / "static"

#: The default address: this machine only.
LOCALHOST = "127.0.0.1"

#: Seconds a client has to complete the TLS handshake.
HANDSHAKE_TIMEOUT = 10.0

_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8"}


class ViewerServer(ThreadingHTTPServer):
    """Serves the page and a scene's content until :meth:`close`.

    Args:
        content: What the page draws (:func:`~legibml.viewer.content.view_content`).
        host: The address to bind; :data:`LOCALHOST` by default.
        port: The port; 0 lets the system choose (:attr:`port` says which).
        feed: The live predictor feed, or ``None``.
        tls: A context to serve HTTPS with (:func:`tls_context`), or ``None`` (HTTP).

    Raises:
        OSError: The address cannot be bound (e.g. the port is taken).
    """

    daemon_threads = True

    def __init__(self, content: dict[str, Any], host: str = LOCALHOST, port: int = 0,
                 feed: LiveFeed | None = None, tls: ssl.SSLContext | None = None) -> None:
        self.body = json.dumps({**content, "live": feed is not None}).encode()
        self.feed = feed
        self.host = host
        self.scheme = "http" if tls is None else "https"
        super().__init__((host, port), _Handler)
        if tls is not None:
            # Each connection's handshake runs in its own thread (finish_request), not in the accepting loop.
            self.socket = tls.wrap_socket(self.socket, server_side=True, do_handshake_on_connect=False)

    def finish_request(self, request: Any, client_address: Any) -> None:
        """Handle one connection in its thread, after its TLS handshake (dropped when that fails or stalls)."""
        if isinstance(request, ssl.SSLSocket):
            request.settimeout(HANDSHAKE_TIMEOUT)
            try:
                request.do_handshake()
            except OSError:  # ssl.SSLError and timeouts included
                return
            request.settimeout(None)
        super().finish_request(request, client_address)

    @property
    def port(self) -> int:
        """The bound port."""
        return int(self.server_address[1])

    @property
    def url(self) -> str:
        """The page's address, e.g. ``http://127.0.0.1:8000/``."""
        return f"{self.scheme}://{self.host}:{self.port}/"

    def close(self) -> None:
        """Stop serving (from another thread than :meth:`serve_forever`'s) and release the socket."""
        self.shutdown()
        self.server_close()


def tls_context(certificate: str | Path, key: str | Path) -> ssl.SSLContext:
    """A server's TLS context from PEM files (e.g. ``openssl req -x509 -newkey rsa:2048 -nodes ...``).

    Raises:
        ConfigError: A file cannot be read, or the key is not the certificate's.
    """
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(certificate, key)
    except OSError as exc:  # ssl.SSLError included
        reason = getattr(exc, "reason", None) or exc.strerror or str(exc)
        raise ConfigError(certificate, "", f"cannot serve HTTPS with it and the key {key} ({reason})") from None
    return context


def static_file(request_path: str) -> Path | None:
    """The file under :data:`STATIC` a request path names, or ``None`` (then the answer is 404).

    Args:
        request_path: The request target's path, percent-encoded as received.
    """
    if not request_path.startswith("/"):
        return None
    parts = unquote(request_path).split("/")[1:]
    if any(part in ("..", ".") or "\\" in part or "\0" in part for part in parts) or "" in parts[:-1]:
        return None
    relative = "/".join(parts) or "index.html"
    candidate = (STATIC / relative).resolve()
    if not candidate.is_relative_to(STATIC) or not candidate.is_file():
        return None
    return candidate


class _Handler(BaseHTTPRequestHandler):
    server_version = "legibml-viewer"

    def do_GET(self) -> None:  # noqa: N802 (the name http.server calls)
        server = cast(ViewerServer, self.server)
        path = urlsplit(self.path).path
        if path == "/api/scene":
            self._send(server.body, "application/json")
        elif path == "/api/live" and server.feed is not None:
            self._send(json.dumps(server.feed.snapshot()).encode(), "application/json")
        else:
            file = static_file(path)
            if file is None:
                self.send_error(HTTPStatus.NOT_FOUND)
            else:
                self._send(file.read_bytes(), _TYPES.get(file.suffix, "application/octet-stream"))

    def _send(self, body: bytes, kind: str) -> None:
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:
        """Requests are not logged (the command prints one line when it starts)."""


def serve(content: dict[str, Any], host: str = LOCALHOST, port: int = 0, predict_from: str | None = None,
          stdin: Iterable[str | bytes] = (), name: str = "predictor", connect: Sequence[str] = DEFAULT_CONNECT,
          listen: Sequence[str] = (), tls: ssl.SSLContext | None = None,
          log: Callable[[str], None] = lambda _: None) -> None:
    """Serve the page until interrupted (Ctrl-C raises :class:`KeyboardInterrupt` here, after closing).

    Args:
        content: What the page draws (:func:`~legibml.viewer.content.view_content`).
        host: The address to bind (:data:`LOCALHOST`: this machine only).
        port: The port; 0 lets the system choose.
        predict_from: ``"stdin"`` (the predictor's reply lines in ``stdin``),
            ``"zenoh"`` (its replies on ``legibml/NAME/belief``), or ``None``.
        stdin: The lines read with ``predict_from="stdin"`` (text, or bytes decoded line by line).
        name: The predictor's NAME with Zenoh.
        connect: Zenoh endpoints to connect to.
        listen: Zenoh endpoints to listen on.
        tls: A context to serve HTTPS with (:func:`tls_context`), or ``None`` (HTTP).
        log: Receives the line saying where the page is.

    Raises:
        ValueError: ``predict_from`` is not one of those.
        ConfigError: A Zenoh endpoint is malformed.
        OSError: The address cannot be bound.
    """
    if predict_from not in (None, "stdin", "zenoh"):
        raise ValueError(f"predict_from must be 'stdin', 'zenoh' or None, got {predict_from!r}")
    feed = None if predict_from is None else LiveFeed()
    server = ViewerServer(content, host, port, feed, tls)
    with contextlib.ExitStack() as stack:
        stack.callback(server.server_close)
        if feed is not None and predict_from == "stdin":
            threading.Thread(target=read_lines, args=(feed, stdin), daemon=True).start()
        elif feed is not None:
            stack.enter_context(subscription(feed, name, connect, listen))
        where = {"stdin": "beliefs from stdin; ",
                 "zenoh": f"beliefs from legibml/{name}/belief via {', '.join(connect)}; ", None: ""}[predict_from]
        log(f"serving    {server.url} ({where}Ctrl-C stops)")
        server.serve_forever()
