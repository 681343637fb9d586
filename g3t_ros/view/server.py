"""The viser web server behind ``g3t view``: bound to exactly the address asked for.

viser moves on to the next free port when its port is taken; here a taken port is an error
(``ServerError``, one line), so that the printed URL is the page.  Port 0 takes any free port.
"""
from __future__ import annotations

import contextlib
import errno
import io
import socket

LOCAL_HOST = "127.0.0.1"
ALL_INTERFACES = "0.0.0.0"


class ServerError(OSError):
    """The viewer's address cannot be served (port in use, unknown host)."""


def check_free(host: str, port: int) -> None:
    """ServerError unless ``host``:``port`` can be bound now (as viser binds: address reuse on)."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((host, port))
    except OSError as exc:
        why = "the port is in use (choose another --port)" if exc.errno == errno.EADDRINUSE else exc.strerror or exc
        raise ServerError(f"cannot serve on {host}:{port}: {why}") from None


def start_server(host: str, port: int, label: str):
    """A running ``viser.ViserServer`` on ``host``:``port`` (its own banner left out: ``url``
    says where it is)."""
    import viser

    if port:
        check_free(host, port)
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    if port and server.get_port() != port:  # taken between the check and viser's bind
        stop_server(server)
        raise ServerError(f"cannot serve on {host}:{port}: the port is in use (choose another --port)")
    return server


def stop_server(server) -> None:
    """Stop ``server`` (and its "Server stopped" line)."""
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


def url(host: str, port: int) -> str:
    """The address to open: this machine's name for ``ALL_INTERFACES``."""
    return f"http://{socket.gethostname() if host == ALL_INTERFACES else host}:{port}"
