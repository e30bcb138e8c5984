"""Opening and closing the viser server: the address asked for or one clear error.

viser moves to the next port when the one asked for is taken; a view that silently appears
elsewhere is worse than a refusal, so the port is checked first and the server's bound port
is compared with it. viser's console banner and its "Server stopped" line are kept off our
stdout (the run's summary line stays the last line).
"""

from __future__ import annotations

import contextlib
import io
import socket

from gazeshare.errors import InputError

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8080


def parse_address(text, default_port=DEFAULT_PORT):
    """``HOST:PORT``, ``HOST`` or ``:PORT`` (port 0: any free port) as ``(host, port)``."""
    text = str(text).strip()
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(default_port)
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got {text!r}") from None
    if not 0 <= port < 65536:
        raise ValueError(f"port must be 0-65535, got {port}")
    return host, port


def _check_free(host, port):
    # port 0 too: any free port binds, but the host must be one this machine has (viser
    # waits forever on an address it cannot bind)
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise InputError(f"view address {host}:{port}: unknown host ({exc.strerror})") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        # the same reuse rule as the server (asyncio sets SO_REUSEADDR on POSIX)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as exc:
            raise InputError(f"view address {host}:{port}: cannot listen there "
                             f"({exc.strerror or exc}); choose another with HOST:PORT, "
                             "e.g. 127.0.0.1:8090") from None


def open_server(host=DEFAULT_HOST, port=DEFAULT_PORT, *, label="gazeshare"):
    """A started ``viser.ViserServer`` on exactly ``host:port`` (port 0: a free one)."""
    try:
        import viser
    except ImportError:  # a broken install: viser is a dependency of gazeshare
        raise InputError("the browser view needs the 'viser' package: "
                         "pip install 'viser>=1.0'") from None
    _check_free(host, port)
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    if port and server.get_port() != port:  # taken between our check and viser's bind
        close_server(server)
        raise InputError(f"view address {host}:{port}: the port is in use; choose another "
                         "with HOST:PORT")
    server.scene.set_up_direction("+y")
    # light the figure without an environment map or shadows: both are slow to prepare in
    # software rendering (a browser without a GPU), and primitives need neither
    server.scene.configure_environment_map(hdri=None)
    server.scene.configure_default_lights(enabled=True, cast_shadow=False)
    server.scene.add_light_ambient("/lights/ambient", intensity=0.9)
    return server


def url_of(server) -> str:
    host = server.get_host()
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else ("[::1]" if host == "::" else host)
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    return f"http://{shown}:{server.get_port()}/"


def close_server(server) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        with contextlib.suppress(Exception):
            server.stop()
