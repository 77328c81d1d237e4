"""The live mode's browser control panel: the output as MJPEG, and its settings over HTTP.

Routes (all on one port, localhost unless another host is given):

* ``GET /`` — the panel page (``stream_cari/data/preview.html``).
* ``GET /stream.mjpg`` — the output frames as ``multipart/x-mixed-replace`` JPEGs.
* ``GET /frame.jpg`` — the newest output frame (503 before the first one).
* ``GET /settings`` — the current settings plus the last second's fps and
  median capture-to-output latency (see :meth:`LiveControls.snapshot`).
* ``POST /settings`` — a JSON object of changes; 200 with the new settings,
  or 400 with ``{"error": ...}`` naming the bad key (nothing is applied).

The server runs on its own threads; writing a frame only stores it, and
each JPEG is encoded once, by the first client that asks for it, so the live
loop never waits for a browser.
"""

from __future__ import annotations

import errno
import json
import logging
import threading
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
#: How often the server checks whether it is to close (Python's default, 0.5 s, held up every live run's end).
SHUTDOWN_POLL_S = 0.05
#: Largest settings request body accepted.
MAX_BODY_BYTES = 64 * 1024


def parse_address(text: str) -> tuple[str, int]:
    """``PORT``, ``:PORT`` or ``HOST:PORT`` → ``(host, port)``; the host defaults to localhost.

    Raises
    ------
    InputError
        Not a port number in 0–65535 (0 picks a free one).
    """
    host, _, port_text = text.rpartition(":")
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(f"preview address must be PORT or HOST:PORT, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise InputError(f"preview port must be in 0-65535, got {port}")
    return host, port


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
        try:
            self._server = ThreadingHTTPServer((host, port), self._handler_class())
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise InputError(f"preview port {port} on {host} is in use; "
                                 f"pick another with --preview {host}:PORT") from None
            raise InputError(f"preview address {host}:{port} cannot be used: {exc.strerror or exc}") from None
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, args=(SHUTDOWN_POLL_S,),
                                        name="stream-cari-preview", daemon=True)
        self._thread.start()

    @property
    def closing(self) -> bool:
        """True once :meth:`close` has begun."""
        return self._closing

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}/"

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

            def log_message(self, format, *args) -> None:  # noqa: A002 - the base class's name
                log.debug("preview %s: " + format, self.address_string(), *args)

            def do_GET(self) -> None:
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
                    self._send_json(HTTPStatus.NOT_FOUND, {"error": f"no such page {path!r}"})

            def do_POST(self) -> None:
                if self.path.split("?", 1)[0] != "/settings":
                    self._send_json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint {self.path!r}"})
                    return
                length = int(self.headers.get("Content-Length") or 0)
                if length > MAX_BODY_BYTES:
                    self._send_json(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, {"error": "settings body too large"})
                    return
                try:
                    changes = json.loads(self.rfile.read(length) or b"null")
                    record = server.controls.update(changes)
                except json.JSONDecodeError as exc:
                    self._send_json(HTTPStatus.BAD_REQUEST, {"error": f"settings are not JSON: {exc}"})
                except InputError as exc:
                    self._send_json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
                else:
                    self._send_json(HTTPStatus.OK, record)

            def _send(self, status: HTTPStatus, content_type: str, body: bytes) -> None:
                self.send_response(status)
                self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def _send_json(self, status: HTTPStatus, record: dict) -> None:
                self._send(status, "application/json", json.dumps(record).encode())

            def _stream(self) -> None:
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
                    except (BrokenPipeError, ConnectionResetError):
                        return

        return Handler
