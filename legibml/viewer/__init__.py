"""A browser and WebXR view of a workspace (``legibml view``).

:func:`view_content` gathers what the page draws (the AR message, the task
states with their barriers, the human model's optimal paths),
:class:`ViewerServer` serves it with the page (``static/``: ``index.html``,
``viewer.js`` and the vendored three.js), :func:`serve` runs it until
interrupted, and :class:`LiveFeed` carries the predictor's latest belief and
the task's progress to the page.
"""

from legibml.viewer.content import check_message, view_content
from legibml.viewer.feed import DEFAULT_CONNECT, LiveFeed, read_lines, subscription
from legibml.viewer.server import LOCALHOST, STATIC, ViewerServer, serve, static_file, tls_context

__all__ = [
    "DEFAULT_CONNECT",
    "LOCALHOST",
    "STATIC",
    "LiveFeed",
    "ViewerServer",
    "check_message",
    "read_lines",
    "serve",
    "static_file",
    "subscription",
    "tls_context",
    "view_content",
]
