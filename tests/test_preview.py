"""The live control panel: settings validation, the HTTP endpoints, and the page in headless Chromium."""

from __future__ import annotations

import json
import shutil
import socket
import threading
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from stream_cari.cli import main
from stream_cari.config import RenderConfig
from stream_cari.controls import LiveControls, LiveSettings, apply_changes, settings_json
from stream_cari.errors import InputError
from stream_cari.io.preview import PreviewServer, parse_address
from stream_cari.warp.caricature import CaricatureParams

START = LiveSettings(CaricatureParams(), RenderConfig())


def get(url: str, timeout_s: float = 5.0) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as reply:
            return reply.status, reply.read()
    except urllib.error.HTTPError as error:
        return error.code, error.read()


def post(url: str, body: bytes) -> tuple[int, dict]:
    request = urllib.request.Request(url, data=body, method="POST", headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=5.0) as reply:
            return reply.status, json.loads(reply.read())
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read())


def test_changes_are_validated_and_name_the_bad_key():
    changed = apply_changes(START, {"style": "local", "strength": 2.5, "organ_weights": {"nose": 2.0},
                                    "mode": "avatar", "cartoon": True})
    record = settings_json(changed)
    assert record["style"] == "local" and record["local_weight"] == 1.0 and record["strength"] == 2.5
    assert record["organ_weights"]["nose"] == 2.0 and record["organ_weights"]["jaw"] == 1.0
    assert changed.render.mode == "avatar" and changed.render.style == "cartoon"
    assert settings_json(apply_changes(START, {"local_weight": 0.3}))["style"] == "custom"
    for changes, named in (({"strength": -1}, "strength"), ({"strength": "big"}, "strength"),
                           ({"style": "cubist"}, "style"), ({"local_weight": 2}, "local_weight"),
                           ({"organ_weights": {"ear": 1}}, "ear"), ({"mode": "hologram"}, "mode"),
                           ({"cartoon": "yes"}, "cartoon"), ({"colour": 1}, "colour"),
                           ({"strength": True}, "strength"), ([1, 2], "JSON object")):
        with pytest.raises(InputError, match=named):
            apply_changes(START, changes)


def test_fps_and_latency_cover_the_last_second():
    controls = LiveControls(START)
    for step in range(50):
        controls.frame_finished(latency_ms=40.0 + step % 3, now_s=10.0 + step / 25)
    snapshot = controls.snapshot(now_s=10.0 + 49 / 25)
    assert snapshot["fps"] == pytest.approx(26, abs=1) and snapshot["latency_ms"] == 41.0
    assert snapshot["frames"] == 50
    assert controls.snapshot(now_s=100.0)["fps"] == 0 and controls.snapshot(now_s=100.0)["latency_ms"] is None


def test_address_parsing():
    assert parse_address("8080") == ("127.0.0.1", 8080)
    assert parse_address(":0") == ("127.0.0.1", 0)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    for text in ("http", "70000", "host:"):
        with pytest.raises(InputError, match="preview"):
            parse_address(text)


def test_endpoints_serve_settings_frames_and_reject_bad_changes():
    controls = LiveControls(START)
    with PreviewServer(("127.0.0.1", 0), controls) as server:
        status, page = get(server.url)
        assert status == 200 and b'id="strength"' in page and b"stream.mjpg" in page
        assert get(server.url + "frame.jpg")[0] == 503  # nothing written yet
        status, body = get(server.url + "settings")
        assert status == 200 and json.loads(body)["strength"] == 1.0
        status, record = post(server.url + "settings", b'{"strength": 2.0}')
        assert status == 200 and record["strength"] == 2.0 and controls.version == 1
        status, record = post(server.url + "settings", b'{"strength": -3}')
        assert status == 400 and "strength" in record["error"] and controls.version == 1
        assert post(server.url + "settings", b"not json")[0] == 400
        assert get(server.url + "nothing")[0] == 404
        picture = np.zeros((48, 64, 3), np.uint8)
        picture[:, 32:] = (0, 0, 255)
        server.write(picture)
        status, jpeg = get(server.url + "frame.jpg")
        decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert status == 200 and decoded.shape == picture.shape and decoded[24, 50, 2] > 200
        # The MJPEG stream's first part is that frame.
        with urllib.request.urlopen(server.url + "stream.mjpg", timeout=5.0) as stream:
            assert "multipart/x-mixed-replace" in stream.headers["Content-Type"]
            head = stream.read(200)
        assert head.startswith(b"--stream-cari-frame\r\nContent-Type: image/jpeg") and b"\xff\xd8" in head


def test_a_port_in_use_is_a_clear_error(tmp_path, astronaut_clip):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(InputError, match=f"preview port {port} on 127.0.0.1 is in use"):
            PreviewServer(("127.0.0.1", port), LiveControls(START))
        # Through the CLI: exit 2, the message, and no recording left behind.
        record = tmp_path / "record.mp4"
        assert main(["live", "--input", str(astronaut_clip), "--preview", str(port), "-o", str(record)]) == 2
        assert not record.exists()


def _chromium_driver():
    """Headless Debian chromium through its chromedriver, or a skip saying what is missing."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e .[test])")
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if browser is None or driver is None:
        pytest.skip("headless Chromium test needs Debian's chromium and chromium-driver (make test installs them)")
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1280,900"):
        options.add_argument(flag)
    return webdriver.Chrome(options=options, service=webdriver.ChromeService(executable_path=driver))


def _wait(condition, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _settings(url: str) -> dict:
    return json.loads(get(url + "settings")[1])


def test_the_panel_in_headless_chromium_changes_strength_and_picture(tmp_path, astronaut_clip,
                                                                     face_model_available):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    from stream_cari.io.sources import open_source
    from stream_cari.live import run_live

    browser = _chromium_driver()
    with open_source(astronaut_clip) as source:
        still = tmp_path / "still.png"
        cv2.imwrite(str(still), next(iter(source)).image)
    # A looped still image is a camera pointed at a photo: any change in the picture is the setting's.
    urls, stop = [], threading.Event()
    reports = []
    live = threading.Thread(target=lambda: reports.append(run_live(
        still, realtime=True, loop=True, preview=("127.0.0.1", 0), stop=stop, announce=urls.append)))
    live.start()
    try:
        url = _wait(lambda: urls and urls[0].split(": ", 1)[1], 60, "the panel to start")
        _wait(lambda: _settings(url)["frames"] >= 30, 60, "30 frames (texture settled)")
        browser.get(url)
        picture = browser.find_element(By.ID, "picture")
        _wait(lambda: browser.execute_script("return arguments[0].naturalWidth", picture) > 0, 20,
              "the MJPEG stream to show in the page")
        slider = browser.find_element(By.ID, "strength")
        _wait(lambda: slider.get_attribute("value") == "1", 10, "the page to show the strength")
        before = []
        for _ in range(2):
            time.sleep(0.5)
            before.append(cv2.imdecode(np.frombuffer(picture.screenshot_as_png, np.uint8), cv2.IMREAD_COLOR))
        slider.click()  # the middle of a 0–3 slider: strength 1.5
        slider.send_keys(Keys.END)  # and then all the way: 3
        _wait(lambda: _settings(url)["strength"] == 3.0, 10, "the settings endpoint to show strength 3")
        assert browser.find_element(By.ID, "strength-value").text == "3.00"
        changed_at = _settings(url)["frames"]
        _wait(lambda: _settings(url)["frames"] >= changed_at + 10, 20, "ten frames with the new strength")
        after = cv2.imdecode(np.frombuffer(picture.screenshot_as_png, np.uint8), cv2.IMREAD_COLOR)
        still_noise = np.abs(before[0].astype(int) - before[1]).mean()
        change = np.abs(after.astype(int) - before[1]).mean()
        assert change > 5 * max(still_noise, 0.1), (change, still_noise)
        snapshot = _settings(url)
        assert snapshot["fps"] > 0 and snapshot["latency_ms"] > 0
    finally:
        browser.quit()
        stop.set()
        live.join(30)
    assert reports and reports[0].frame_errors == 0 and reports[0].preview_url == url


def raw_request(port: int, request: bytes, host: str = "127.0.0.1") -> tuple[int, dict]:
    """Send ``request`` as it is and read the answer to the end: (status, JSON body)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family) as connection:
        connection.settimeout(10.0)
        connection.connect((host, port))
        connection.sendall(request)
        connection.shutdown(socket.SHUT_WR)  # all of the request is sent: a short body ends here
        reply = b""
        while chunk := connection.recv(65536):
            reply += chunk
    head, _, body = reply.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(body)


def settings_request(port: int, body: bytes, headers: dict[str, str] | None = None) -> tuple[int, dict]:
    fields = {"Host": f"127.0.0.1:{port}", "Content-Type": "application/json", "Content-Length": str(len(body)),
              "Connection": "close"} | (headers or {})
    head = "".join(f"{name}: {value}\r\n" for name, value in fields.items() if value is not None)
    return raw_request(port, f"POST /settings HTTP/1.1\r\n{head}\r\n".encode("latin-1") + body)


@pytest.fixture
def panel():
    controls = LiveControls(START)
    with PreviewServer(("127.0.0.1", 0), controls) as server:
        yield server, controls


def test_another_site_cannot_change_the_settings(panel):
    server, controls = panel
    port = server.port
    # A cross-site form posts text/plain; a page elsewhere sends its own Origin.
    status, record = settings_request(port, b'{"strength": 2}', {"Content-Type": "text/plain"})
    assert status == 415 and "application/json" in record["error"]
    status, record = settings_request(port, b'{"strength": 2}', {"Origin": "http://evil.example"})
    assert status == 403 and "evil.example" in record["error"]
    assert controls.version == 0
    status, record = settings_request(port, b'{"strength": 2}', {"Origin": f"http://127.0.0.1:{port}"})
    assert status == 200 and record["strength"] == 2.0


@pytest.mark.parametrize("request_line", ["GET /settings", "GET /frame.jpg", "GET /stream.mjpg", "GET /",
                                          "POST /settings"])
def test_a_foreign_host_name_is_refused(panel, request_line):
    """DNS rebinding: evil.example resolved to 127.0.0.1 sends its own name as the Host."""
    server, controls = panel
    server.write(np.zeros((8, 8, 3), np.uint8))
    body = b'{"strength": 2}'
    request = (f"{request_line} HTTP/1.1\r\nHost: evil.example:{server.port}\r\nContent-Type: application/json\r\n"
               f"Content-Length: {len(body)}\r\n\r\n").encode() + body
    status, record = raw_request(server.port, request)
    assert status == 403 and "Host" in record["error"]
    status, _ = raw_request(server.port, f"GET /settings HTTP/1.1\r\nHost: localhost:{server.port}\r\n"
                                         f"Connection: close\r\n\r\n".encode())
    assert status == 200 and controls.version == 0


@pytest.mark.parametrize("body, headers, expected", [
    (b'{"style": ["a"]}', {}, "style"),
    (b'{"style": {"a": 1}}', {}, "style"),
    (b'{"mode": ["avatar"]}', {}, "mode"),
    (b'{"strength": ' + b"9" * 400 + b"}", {}, "400 digits"),
    (b'{"strength": ' + b"9" * 5000 + b"}", {}, "not JSON"),
    (b"[" * 30000 + b"]" * 30000, {}, "not JSON"),
    (b'{"strength": 1e308}', {}, "strength"),
    (b'{"organ_weights": {"mouth": 1e300}}', {}, "organ_weights"),
    (b'{"strength": 2}', {"Content-Length": "abc"}, "Content-Length"),
    (b'{"strength": 2}', {"Content-Length": "-1"}, "Content-Length"),
    (b'{"strength": 2}', {"Content-Length": "\u00b2"}, "Content-Length"),
    (b'{"strength": 2}', {"Content-Length": "40"}, "the body ended after 15 of"),
    (b"\xff\xfe{", {}, "not JSON"),
])
def test_malformed_settings_get_a_400_answer(panel, body, headers, expected):
    server, controls = panel
    status, record = settings_request(server.port, body, headers)
    assert status == 400 and expected in record["error"], record
    assert controls.version == 0
    assert get(server.url + "settings")[0] == 200  # still serving


def test_a_body_slower_than_its_time_gets_a_408(panel, monkeypatch):
    from stream_cari.io import preview

    server, controls = panel
    monkeypatch.setattr(preview, "BODY_TIMEOUT_S", 0.3)
    with socket.create_connection(("127.0.0.1", server.port), timeout=10.0) as connection:
        connection.sendall(f"POST /settings HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\nContent-Type: "
                           f"application/json\r\nContent-Length: 40\r\n\r\n{{\"strength\"".encode())
        reply = b""
        while chunk := connection.recv(65536):
            reply += chunk
    assert reply.startswith(b"HTTP/1.1 408") and b"did not come within" in reply and controls.version == 0


def _closed_by_server(connection: socket.socket) -> bool:
    """Whether the server has closed ``connection`` (waiting up to its timeout for it to)."""
    try:
        return connection.recv(4096) == b""
    except ConnectionResetError:
        return True


def test_connections_are_bounded(monkeypatch):
    from stream_cari.io import preview

    monkeypatch.setattr(preview, "MAX_CONNECTIONS", 4)
    with PreviewServer(("127.0.0.1", 0), LiveControls(START)) as server:
        threads_before = threading.active_count()
        held = [socket.create_connection(("127.0.0.1", server.port), timeout=10.0) for _ in range(4)]
        extra = []
        try:
            _wait(lambda: threading.active_count() == threads_before + 4, 10, "four connection threads")
            extra = [socket.create_connection(("127.0.0.1", server.port), timeout=10.0) for _ in range(6)]
            assert all(connection.recv(4096).startswith(b"HTTP/1.1 503") for connection in extra)
            assert threading.active_count() == threads_before + 4
        finally:
            for connection in held + extra:
                connection.close()
        _wait(lambda: get(server.url + "settings")[0] == 200, 10, "the panel to serve again")


def test_idle_and_slow_clients_are_closed(monkeypatch):
    from stream_cari.io import preview

    monkeypatch.setattr(preview, "REQUEST_TIMEOUT_S", 0.5)
    with PreviewServer(("127.0.0.1", 0), LiveControls(START)) as server:
        with socket.create_connection(("127.0.0.1", server.port), timeout=10.0) as idle:
            assert _closed_by_server(idle)
        # A request a byte at a time, slower than its time allows, is cut off.
        with socket.create_connection(("127.0.0.1", server.port), timeout=10.0) as slow:
            try:
                for byte in b"GET /settings HTTP/1.1\r\nHost: 127.0.0.1\r\n":
                    slow.send(bytes([byte]))
                    time.sleep(0.05)
            except OSError:
                pass
            assert _closed_by_server(slow)
        assert get(server.url + "settings")[0] == 200


def test_the_panel_listens_on_ipv6():
    if not socket.has_ipv6:
        pytest.skip("no IPv6 on this machine")
    assert parse_address("[::1]:8080") == ("::1", 8080)
    with pytest.raises(InputError, match="brackets"):
        parse_address("::1:8080")
    try:
        server = PreviewServer(("::1", 0), LiveControls(START))
    except InputError as exc:
        pytest.skip(f"IPv6 loopback not available: {exc}")
    with server:
        assert server.url == f"http://[::1]:{server.port}/"
        status, record = raw_request(server.port, f"GET /settings HTTP/1.1\r\nHost: [::1]:{server.port}\r\n"
                                                  f"Connection: close\r\n\r\n".encode(), host="::1")
        assert status == 200 and record["strength"] == 1.0
