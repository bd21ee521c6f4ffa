"""``recv --view``: the live page opened in a real headless browser (Debian's chromium,
WebGL in software): the skeletons are drawn in the joint colours, side by side, and the
panel shows the live figures of both performers."""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import socket
import subprocess
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from node.view import JOINT_COLOURS, panel_text, parse_address
from tests.node._procs import Nodes, free_udp_port

CHROMIUM = next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser")) if p), None)
needs_browser = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no headless browser: apt-get update && apt-get install -y chromium",
)
WIDTH, HEIGHT = 1280, 720


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[Nodes]:
    started = Nodes(tmp_path)
    yield started
    started.close()


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Browser:
    """Headless chromium driven over its DevTools protocol (websockets, which viser brings):
    the page is loaded in real time and read when it shows what the test waits for, so a
    loaded machine only makes it slower, never wrong. WebGL runs in software (SwiftShader)."""

    def __init__(self, tmp: Path) -> None:
        assert CHROMIUM is not None
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--hide-scrollbars", "--no-first-run",
             f"--window-size={WIDTH},{HEIGHT}", "--remote-debugging-port=0",
             f"--user-data-dir={tmp / 'chromium'}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.proc.stderr is not None
        for line in self.proc.stderr:  # it says where it listens, first thing
            if m := re.search(r"DevTools listening on ws://([^/]+)/", line):
                break
        else:
            raise AssertionError("chromium exited before it listened")
        with urllib.request.urlopen(f"http://{m[1]}/json/list", timeout=30) as r:
            page = next(t for t in json.load(r) if t["type"] == "page")
        from websockets.sync.client import connect

        self.ws = connect(page["webSocketDebuggerUrl"], max_size=1 << 26)
        self._id = 0

    def call(self, method: str, **params: object) -> dict[str, object]:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.ws.recv(timeout=60))
            if reply.get("id") == self._id:
                assert "error" not in reply, reply
                return dict(reply["result"])

    def text(self) -> str:
        js = "document.body ? document.body.innerText : ''"
        res = self.call("Runtime.evaluate", expression=js, returnByValue=True)
        value = res["result"].get("value", "")  # type: ignore[attr-defined]
        return re.sub(r"\s+", " ", str(value))

    def screenshot(self) -> bytes:
        return base64.b64decode(str(self.call("Page.captureScreenshot", format="png")["data"]))

    def close(self) -> None:
        self.ws.close()
        self.proc.kill()
        self.proc.wait()
        assert self.proc.stderr is not None
        self.proc.stderr.close()


def _hue_masks(img: np.ndarray) -> dict[str, np.ndarray]:
    """Pixels of each joint colour, by hue (the page shades and tone-maps the colours it is
    given, so their exact values on screen depend on the light): green, blue, orange, red;
    and the grey of the bones."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return {
        "received": (g > r + 40) & (g > b + 40),
        "recovered": (b > r + 60) & (b > g + 60),
        "interpolated": (r > b + 80) & (g > b + 30) & (r > g + 20),
        "held": (r > g + 80) & (r > b + 80) & (abs(g - b) < 40),
        "bones": (abs(r - g) < 8) & (abs(g - b) < 8) & (r < 200) & (r > 60),
    }


def test_view_address_and_panel_text() -> None:
    assert parse_address("8080") == ("127.0.0.1", 8080)
    assert parse_address("0.0.0.0:9") == ("0.0.0.0", 9)
    for bad in ("x", "70000", "host:", "0"):
        with pytest.raises(ValueError, match="--view"):
            parse_address(bad)
    from codec.stream.receiver import ReceiverStats, TakeStats

    st = ReceiverStats(frames=10, live_sessions=1, keys_received_share=0.75)
    st.takes = [TakeStats("0000abcd", performer="A|b<c>", frames=10, latency_s=1.07)]
    text = panel_text(st, 12, 10)
    assert "A_b_c_" in text and "| 10 | 100.0% |" in text and "lost 25.0 %" in text
    assert "2 dropped" in text


@needs_browser
def test_the_view_page_shows_both_performers_and_live_figures(nodes: Nodes, tmp_path: Path) -> None:
    pytest.importorskip("viser", reason="pip install 'mocap-node[view]'")
    import matplotlib.image

    port, relay_port, recv_port = _free_tcp_port(), free_udp_port(), free_udp_port()
    recv_url, relay_url = f"udp://127.0.0.1:{recv_port}", f"udp://127.0.0.1:{relay_port}"
    rx = nodes.start(
        "recv", "--link", recv_url, "--view", str(port), "--stats-json",
        str(tmp_path / "s.json"), ready=True, tty=True,
    )  # fmt: skip
    rx.wait_ready()
    assert f"view: http://127.0.0.1:{port}/" in rx.stderr
    relay = nodes.start(
        "relay", "--listen", relay_url, "--forward", recv_url, "--loss", "ge:0.3,5", ready=True
    )
    relay.wait_ready()
    for clip, name in (("builtin:jump", "Ana"), ("builtin:flip", "Bob")):
        nodes.start(
            "send", clip, "--link", relay_url, "--preset", "interactive", "--loop",
            "--performer", name, "--quiet",
        )  # fmt: skip
    rx.wait_status(performers=2, frames=90)
    url = f"http://127.0.0.1:{port}/"
    browser = _Browser(tmp_path)
    try:
        browser.call("Page.enable")
        browser.call(
            "Emulation.setDeviceMetricsOverride",
            width=WIDTH, height=HEIGHT, deviceScaleFactor=1, mobile=False,
        )  # fmt: skip
        browser.call("Page.navigate", url=url)
        # until the panel shows both performers and the scene has joints drawn (a loaded
        # machine renders in software slowly; a broken view never gets there)
        deadline = time.monotonic() + 90
        dismiss = (
            "document.querySelectorAll('[class*=Notification] button').forEach(b => b.click())"
        )
        while True:
            browser.call("Runtime.evaluate", expression=dismiss)  # the software-WebGL notice
            text = browser.text()
            png = browser.screenshot()
            img = (matplotlib.image.imread(io.BytesIO(png)) * 255).astype(np.uint8)
            masks = _hue_masks(img)
            drawn = any(masks[k].sum() > 300 for k in ("received", "recovered"))
            if (" live" in text and "Ana" in text and "Bob" in text and drawn) or (
                time.monotonic() > deadline
            ):
                break
    finally:
        browser.close()
    shot = tmp_path / "view.png"
    shot.write_bytes(png)
    rx.interrupt()
    st = json.loads((tmp_path / "s.json").read_text())

    # the skeletons: joint-coloured pixels in the scene, some left and some right of the
    # middle (two performers side by side), none in the sky's top rows
    assert img.shape[:2] == (HEIGHT, WIDTH)
    assert set(masks) - {"bones"} == {s.name.lower() for s in JOINT_COLOURS}
    joints = masks["received"] | masks["recovered"] | masks["interpolated"] | masks["held"]
    scene = joints[150:650, 250:860]  # left of the panel, below the notices
    xs = np.nonzero(scene)[1]
    assert len(xs) > 300, f"only {len(xs)} joint pixels"
    mid = (WIDTH // 2) - 250
    assert (xs < mid).sum() > 100 and (xs > mid).sum() > 100, (xs.min(), xs.max())
    assert masks["bones"][150:650, 250:860].sum() > 100  # bones (and the grid's lines)
    assert not joints[:100, 320:860].any()  # the sky above them is empty

    # the panel: the text of the page once it ran, with both performers' live figures
    m = re.search(r"(\d+) live ?, (\d+) frames, keys lost ([\d.]+) %, recovered ([\d.]+) %", text)
    assert m is not None, text[-3000:]
    live, frames, lost, recovered = int(m[1]), int(m[2]), float(m[3]), float(m[4])
    assert live == 2 and 90 <= frames <= st["frames"]
    assert 5.0 < lost < 60.0 and 0.0 < recovered < lost  # ~30 % lost, part recovered
    assert re.search(r"decode p50 [\d.]+ / p99 [\d.]+ ms", text)
    for name in ("Ana", "Bob"):
        figures = r"(\d+) ([\d.]+)% ([\d.]+)% ([\d.]+)/([\d.]+) (\d+) ([\d.]+)s"
        row = re.search(rf"{name} {figures}", text)
        assert row is not None, (name, text[-3000:])
        assert int(row[1]) > 0 and abs(float(row[7]) - (29 / 30 + 0.1)) < 0.01  # latency
    if os.environ.get("MOCAP_VIEW_PNG"):  # the README's screenshot: MOCAP_VIEW_PNG=docs/view.png
        shutil.copy(shot, os.environ["MOCAP_VIEW_PNG"])


def test_demo_view_prints_the_url_and_serves_the_streams(nodes: Nodes) -> None:
    """``demo --view``: the motions streamed live into the view; the URL it prints serves
    the page while it runs, and it reports what it played."""
    pytest.importorskip("viser", reason="pip install 'mocap-node[view]'")
    import urllib.request

    port = _free_tcp_port()
    demo = nodes.start("demo", "--view", str(port), "--duration", "6")
    url = demo.wait_until(lambda t: m[1] if (m := re.search(r"view: (\S+)", t)) else None, "url")
    assert url == f"http://127.0.0.1:{port}/"
    with urllib.request.urlopen(url, timeout=30) as page:
        assert page.status == 200 and b"<html" in page.read(2000).lower()
    text = demo.finish(60)
    m = re.search(r"played (\d+) frames of 3 performers; keys lost ([\d.]+) %", text)
    assert m is not None, text
    assert int(m[1]) > 3 * 30 and 5.0 < float(m[2]) < 80.0


def test_a_stalled_view_keeps_one_frame_a_take_and_never_holds_up_publish() -> None:
    """The drawing thread stuck (a browser that does not read, say): ``publish`` still
    returns at once, keeping only each take's newest frame (the rest are dropped, never
    queued), and the view draws that one when it can."""
    pytest.importorskip("viser", reason="pip install 'mocap-node[view]'")
    import threading

    from codec.stream import StreamEncoder, StreamReceiver, preset
    from node.view import LiveView
    from sim.synth import builtin_motion

    m = builtin_motion("walk", 30.0, 4.0)
    rx = StreamReceiver(margin_s=0.0)
    encs = [StreamEncoder(preset("interactive", m.skeleton, performer=n)) for n in "AB"]
    keys = encs[0].config.layout.keys_from_motion(m)
    view = LiveView("127.0.0.1", _free_tcp_port())
    release, drawn = threading.Event(), []
    real_draw = view._draw

    def stuck_draw(place: int, slot: object) -> None:
        release.wait()  # the view's thread blocks here until the test lets it go
        drawn.append(slot)
        real_draw(place, slot)  # type: ignore[arg-type]

    view._draw = stuck_draw  # type: ignore[method-assign]
    try:
        newest: dict[int, int] = {}
        for t in range(m.n_frames):
            for e in encs:
                for p in (e.config_packets() if t % 15 == 0 else []) + e.push(keys[t]):
                    rx.handle(p, t / 30)
            frames = rx.poll(t / 30)
            view.publish(frames, rx)  # returns although the drawing is stuck
            for f in frames:
                newest[f.take] = f.index
        assert view.published == rx.frames > 2 * 60
        with view._lock:
            assert {i: s.frame.index for i, s in view._slots.items()} == newest
        release.set()
        deadline = time.monotonic() + 30
        while view.drawn < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        # the stuck turn drew what it had taken; after it, only the newest frames remain
        assert view.drawn <= 4 and view.published - view.drawn > 100
    finally:
        release.set()
        view.close()
