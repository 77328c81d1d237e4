"""The live mode's browser control panel: the output as MJPEG, and its settings over HTTP.

Routes (all on one port, localhost unless another host is given):

* ``GET /`` — the panel page (``stream_cari/data/preview.html``).
* ``GET /stream.mjpg`` — the output frames as ``multipart/x-mixed-replace`` JPEGs.
* ``GET /frame.jpg`` — the newest output frame (503 before the first one).
* ``GET /settings`` — the current settings plus the last second's fps and
  median capture-to-output latency (see :meth:`LiveControls.snapshot`).
* ``POST /settings`` — a JSON object of changes; 200 with the new settings,
  or 400 with ``{"error": ...}`` naming the bad key (nothing is applied).

The panel has no login, so it answers only its own page. Every request's
``Host`` must name the address it listens on (``127.0.0.1``, ``localhost``,
``[::1]``, the host it was given, or the address the client reached): another
site's name pointed at this machine (DNS rebinding) gets 403. A ``POST`` must
carry ``Content-Type: application/json``, which a cross-site form cannot
send without the browser asking first, and an ``Origin``, when sent, equal
to the panel's own. Any malformed request gets a JSON error, never a dropped
connection. A client has :data:`REQUEST_TIMEOUT_S` for a request's line and
headers (an idle connection is closed then) and :data:`BODY_TIMEOUT_S` for
its body, and at most :data:`MAX_CONNECTIONS` are served at once, each on a
thread of its own.

The server runs on its own threads; writing a frame only stores it, and
each JPEG is encoded once, by the first client that asks for it, so the live
loop never waits for a browser.
"""

from __future__ import annotations

import errno
import io
import json
import logging
import socket
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

import cv2
import numpy as np

from stream_cari.controls import LiveControls
from stream_cari.errors import InputError, StreamCariError

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
JPEG_QUALITY = 80
MJPEG_BOUNDARY = "stream-cari-frame"
#: How long an MJPEG client waits for a new frame before checking whether the server is closing.
FRAME_WAIT_S = 0.5
#: How often the server checks whether it is to close (Python's default, 0.5 s, would hold up every live run's end).
SHUTDOWN_POLL_S = 0.05
#: Largest settings request body accepted.
MAX_BODY_BYTES = 64 * 1024
#: Seconds a client has for a request's line and headers, counted from the end of the last request
#: on the connection (or its opening): an idle connection is closed then.
REQUEST_TIMEOUT_S = 10.0
#: Seconds a client has to send a request's body once its headers are in.
BODY_TIMEOUT_S = 5.0
#: Seconds a write to a client may wait for it to take the data (a stream nobody reads).
WRITE_TIMEOUT_S = 10.0
#: Connections served at once; one more is answered 503 and closed.
MAX_CONNECTIONS = 16
#: Names every panel answers to, beside the host it listens on and the address a client reached.
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


def parse_address(text: str) -> tuple[str, int]:
    """``PORT``, ``:PORT``, ``HOST:PORT`` or ``[IPv6]:PORT`` → ``(host, port)``; the host defaults to localhost.

    Raises
    ------
    InputError
        Not a port number in 0–65535 (0 picks a free one), or an IPv6
        address without its brackets.
    """
    if text.startswith("["):
        host, closed, rest = text[1:].partition("]")
        if not closed or not rest.startswith(":"):
            raise InputError(f"preview address must be PORT, HOST:PORT or [IPv6]:PORT, got {text!r}")
        port_text = rest[1:]
    else:
        host, _, port_text = text.rpartition(":")
        if ":" in host:
            raise InputError(f"preview address: an IPv6 address goes in brackets, as in [::1]:8080, got {text!r}")
    host = host or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(f"preview address must be PORT or HOST:PORT, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise InputError(f"preview port must be in 0-65535, got {port}")
    return host, port


def _bracketed(host: str) -> str:
    """``host`` as it stands in a URL or a ``Host`` header: an IPv6 address in brackets."""
    return f"[{host}]" if ":" in host else host


class _DeadlineReader(io.RawIOBase):
    """A socket's bytes, each read waiting no later than :attr:`deadline` (``time.monotonic``).

    A socket's own timeout bounds each wait; a client sending a byte at a
    time would hold its thread for ever. This bounds a whole request.
    """

    def __init__(self, connection: socket.socket) -> None:
        super().__init__()
        self._connection = connection
        self.deadline = float("inf")

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        remaining = self.deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError("the client took too long to send its request")
        self._connection.settimeout(remaining)
        return self._connection.recv_into(buffer)


class _BoundedServer(ThreadingHTTPServer):
    """A threading HTTP server that serves at most :data:`MAX_CONNECTIONS` at once, on IPv4 or IPv6."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], handler) -> None:
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        super().__init__(address, handler)

    def process_request(self, request, client_address) -> None:
        if not self._slots.acquire(blocking=False):
            body = b'{"error": "too many connections"}'
            try:
                request.setblocking(False)
                request.send(b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\n"
                             b"Content-Length: %d\r\nConnection: close\r\n\r\n%s" % (len(body), body))
            except OSError:
                pass
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._slots.release()
            raise

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    def handle_error(self, request, client_address) -> None:
        # A client that misbehaves or leaves is no error of the run's: no traceback on the terminal.
        log.debug("preview: request from %s failed", client_address, exc_info=True)


class PreviewServer:
    """Serves the panel for one live run.

    Parameters
    ----------
    address : (str, int)
        Host and port to listen on; port 0 takes a free one (see :attr:`url`).
    controls : LiveControls
        Read for ``GET /settings``, changed by ``POST /settings``.

    Raises
    ------
    InputError
        The port is in use, or the host is not an address of this machine.
    """

    def __init__(self, address: tuple[str, int], controls: LiveControls) -> None:
        self.controls = controls
        self._page = resources.files("stream_cari.data").joinpath("preview.html").read_bytes()
        self._condition = threading.Condition()
        self._frame: np.ndarray | None = None
        self._frame_number = 0
        self._jpeg: tuple[int, bytes] | None = None
        self._closing = False
        host, port = address
        self._host = host
        try:
            self._server = _BoundedServer((host, port), self._handler_class())
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise InputError(f"preview port {port} on {host} is in use; "
                                 f"pick another with --preview {host}:PORT") from None
            raise InputError(f"preview address {host}:{port} cannot be used: {exc.strerror or exc}") from None
        self._thread = threading.Thread(target=self._server.serve_forever, args=(SHUTDOWN_POLL_S,),
                                        name="stream-cari-preview", daemon=True)
        self._thread.start()

    @property
    def closing(self) -> bool:
        """True once :meth:`close` has begun."""
        return self._closing

    @property
    def port(self) -> int:
        return self._server.server_address[1]

    @property
    def url(self) -> str:
        return f"http://{_bracketed(self._server.server_address[0])}:{self.port}/"

    def answers_to(self, host_header: str | None, reached: str) -> bool:
        """Whether a request's ``Host`` header names this panel: a loopback name, the host it was
        given, or ``reached`` (the local address the client connected to), with its port."""
        if not host_header:
            return False
        names = {*LOOPBACK_NAMES, _bracketed(self._host), _bracketed(reached.split("%")[0])}
        allowed = {f"{name}:{self.port}".lower() for name in names}
        if self.port == 80:
            allowed |= {name.lower() for name in names}
        return host_header.strip().lower() in allowed

    def write(self, image_bgr: np.ndarray) -> None:
        """Offer the newest output frame (BGR uint8, shape (H, W, 3)); a copy is kept."""
        with self._condition:
            self._frame = image_bgr.copy()
            self._frame_number += 1
            self._condition.notify_all()

    def jpeg(self, after: int = 0, timeout_s: float | None = None) -> tuple[int, bytes] | None:
        """The newest frame numbered above ``after``, JPEG-encoded; None on timeout or closing."""
        with self._condition:
            if not self._condition.wait_for(lambda: self._closing or self._frame_number > after, timeout_s):
                return None
            if self._closing:
                return None
            if self._jpeg is not None and self._jpeg[0] == self._frame_number:
                return self._jpeg
            number, frame = self._frame_number, self._frame
        ok, encoded = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise StreamCariError("preview: JPEG encoding failed")
        with self._condition:
            self._jpeg = (number, encoded.tobytes())
            return self._jpeg

    def close(self) -> None:
        """Stop serving; open streams end within :data:`FRAME_WAIT_S`."""
        with self._condition:
            self._closing = True
            self._condition.notify_all()
        self._server.shutdown()
        self._server.server_close()
        self._thread.join()

    def __enter__(self) -> "PreviewServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _handler_class(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def setup(self) -> None:
                super().setup()
                self._reader = _DeadlineReader(self.connection)
                self.rfile = io.BufferedReader(self._reader)

            def handle_one_request(self) -> None:
                # The next request's line and headers must come within the time, or the connection ends.
                self._reader.deadline = time.monotonic() + REQUEST_TIMEOUT_S
                super().handle_one_request()

            def log_message(self, format, *args) -> None:  # noqa: A002 - the base class's name
                log.debug("preview %s: " + format, self.address_string(), *args)

            def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
                # The base class's errors (a malformed request line or header, an unknown method) in
                # JSON too, as every other answer of the panel.
                status = HTTPStatus(code)
                self._send_json(status, {"error": message or status.phrase})

            def _refused(self) -> bool:
                """Answer 403 (and True) unless the request names this panel as its host."""
                reached = self.connection.getsockname()[0]
                if server.answers_to(self.headers.get("Host"), reached):
                    return False
                self._send_json(HTTPStatus.FORBIDDEN, {"error": "this panel answers only at its own address "
                                                                f"({server.url}); Host header refused"})
                return True

            def do_GET(self) -> None:
                if self._refused():
                    return
                path = self.path.split("?", 1)[0]
                if path == "/":
                    self._send(HTTPStatus.OK, "text/html; charset=utf-8", server._page)
                elif path == "/settings":
                    self._send_json(HTTPStatus.OK, server.controls.snapshot())
                elif path == "/frame.jpg":
                    latest = server.jpeg(timeout_s=0)
                    if latest is None:
                        self._send_json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": "no frame yet"})
                    else:
                        self._send(HTTPStatus.OK, "image/jpeg", latest[1])
                elif path == "/stream.mjpg":
                    self._stream()
                else:
                    self._send_json(HTTPStatus.NOT_FOUND, {"error": f"no such page {path[:100]!r}"})

            def do_POST(self) -> None:
                if self._refused():
                    return
                if self.path.split("?", 1)[0] != "/settings":
                    self._send_json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint {self.path[:100]!r}"})
                    return
                origin = self.headers.get("Origin")
                if origin is not None and origin.lower() != f"http://{self.headers['Host'].strip().lower()}":
                    self._send_json(HTTPStatus.FORBIDDEN, {"error": f"a request from {origin[:100]!r} may not "
                                                                    "change the settings"})
                    return
                media_type = (self.headers.get("Content-Type") or "").split(";", 1)[0].strip().lower()
                if media_type != "application/json":
                    self._send_json(HTTPStatus.UNSUPPORTED_MEDIA_TYPE,
                                    {"error": "settings must be sent as Content-Type: application/json"})
                    return
                body = self._body()
                if body is None:
                    return
                try:
                    changes = json.loads(body or b"null")
                    record = server.controls.update(changes)
                except InputError as exc:
                    self._send_json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
                except (ValueError, RecursionError) as exc:  # not JSON, too deep, a number past its limit
                    self._send_json(HTTPStatus.BAD_REQUEST, {"error": f"settings are not JSON: {str(exc)[:200]}"})
                else:
                    self._send_json(HTTPStatus.OK, record)

            def _body(self) -> bytes | None:
                """The request's body, read within :data:`BODY_TIMEOUT_S`; None once an error is answered."""
                if self.headers.get("Transfer-Encoding"):
                    self._send_json(HTTPStatus.LENGTH_REQUIRED, {"error": "send the settings with a Content-Length"})
                    return None
                length_text = (self.headers.get("Content-Length") or "0").strip()
                if not (length_text.isascii() and length_text.isdigit()):
                    self._send_json(HTTPStatus.BAD_REQUEST,
                                    {"error": f"Content-Length must be a byte count, got {length_text[:40]!r}"})
                    return None
                length = int(length_text)
                if length > MAX_BODY_BYTES:
                    self._send_json(HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                                    {"error": f"settings body too large (at most {MAX_BODY_BYTES} bytes)"})
                    return None
                self._reader.deadline = time.monotonic() + BODY_TIMEOUT_S
                try:
                    body = self.rfile.read(length)
                except TimeoutError:
                    self._send_json(HTTPStatus.REQUEST_TIMEOUT, {
                        "error": f"the body did not come within {BODY_TIMEOUT_S:g} s of its headers"})
                    return None
                if len(body) < length:
                    self._send_json(HTTPStatus.BAD_REQUEST, {
                        "error": f"the body ended after {len(body)} of its Content-Length's {length} bytes"})
                    return None
                return body

            def _send(self, status: HTTPStatus, content_type: str, body: bytes) -> None:
                self.connection.settimeout(WRITE_TIMEOUT_S)
                self.send_response(status)
                self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                if status >= 400 and status != HTTPStatus.NOT_FOUND:
                    # What is left of a refused request would be read as the next one.
                    self.send_header("Connection", "close")
                    self.close_connection = True
                self.end_headers()
                self.wfile.write(body)

            def _send_json(self, status: HTTPStatus, record: dict) -> None:
                self._send(status, "application/json", json.dumps(record).encode())

            def _stream(self) -> None:
                self.connection.settimeout(WRITE_TIMEOUT_S)
                self.send_response(HTTPStatus.OK)
                self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={MJPEG_BOUNDARY}")
                self.send_header("Cache-Control", "no-store")
                self.send_header("Connection", "close")
                self.end_headers()
                self.close_connection = True
                shown = 0
                while True:
                    latest = server.jpeg(after=shown, timeout_s=FRAME_WAIT_S)
                    if latest is None:
                        if server.closing:
                            return
                        continue
                    shown, data = latest
                    try:
                        self.wfile.write(f"--{MJPEG_BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                                         f"Content-Length: {len(data)}\r\n\r\n".encode() + data + b"\r\n")
                    except OSError:  # the client left, or stopped reading for WRITE_TIMEOUT_S
                        return

        return Handler
