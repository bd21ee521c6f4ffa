"""``recv --view``: a live 3D view of the decoded performers in the browser (viser).

The receive loop hands every turn's frames to :meth:`LiveView.publish`, which only keeps
the newest frame of each take in a slot (a dict assignment under a lock) and, every
STATS_EVERY_S, a snapshot of the statistics. A thread of its own draws the slots at
DRAW_HZ into viser's scene (which serves the browser from its own thread): a frame the view
is behind on is replaced, never queued, so the view can never slow the decoding down or
grow its memory, however slow the browser or the link to it.

Each performer is drawn side by side (SPACING_M apart along x, in the order they joined)
on a ground grid: bones grey, joints coloured by how they arrived this frame
(:data:`JOINT_COLOURS`); the panel shows each take's loss, recovered share, decode times,
deadline misses and latency.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from codec.errors import ConfigError
from codec.stream import OutputFrame, ReceiverStats, StreamReceiver, Take
from codec.stream.keys import JointStatus

# RGB of a joint by how it arrived (codec.stream.keys.JointStatus); the test that looks at
# the page in a browser finds the skeleton by these.
JOINT_COLOURS: dict[JointStatus, tuple[int, int, int]] = {
    JointStatus.RECEIVED: (20, 160, 60),  # green
    JointStatus.RECOVERED: (30, 90, 230),  # blue: by LDPC (or the copy)
    JointStatus.INTERPOLATED: (245, 150, 20),  # orange
    JointStatus.HELD: (220, 30, 30),  # red: no later key yet
}
BONE_COLOUR = (110, 110, 110)


def _to_linear(rgb: np.ndarray) -> np.ndarray:
    """sRGB (as on screen) -> linear light, the space viser's colours are given in (the
    page encodes them back to sRGB), so the screen shows the colours named here."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.round(lin * 255.0).astype(np.uint8)


_PALETTE = _to_linear(np.array([JOINT_COLOURS[JointStatus(i)] for i in range(4)]))
_BONES = _to_linear(np.array(BONE_COLOUR))
# Redraws a second: the stream's rate; a faster browser gains nothing.
DRAW_HZ = 30.0
# Statistics snapshots a second at most (rx.stats() costs ~1 ms: percentiles).
STATS_EVERY_S = 0.5
# Performers stand this far apart along x, so two on the same spot stay apart.
SPACING_M = 2.0
# A take that has ended leaves the view once it has shown nothing for this long.
GONE_AFTER_S = 1.0
JOINT_SIZE_M = 0.07


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to 127.0.0.1 (this machine only:
    the page has no authentication)."""
    host, _, port_s = text.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"--view: expected [HOST:]PORT, got {text!r}") from None
    if not 1 <= port <= 65535:
        raise ConfigError(f"--view: port must be in [1, 65535], got {port}")
    return host, port


def open_view(address: str) -> LiveView:
    """The view at ``[HOST:]PORT``, serving; one clear error line if viser is missing."""
    host, port = parse_address(address)
    try:
        import viser  # noqa: F401
    except ImportError:
        raise ConfigError(
            "--view needs viser: pip install 'mocap-node[view]' (or pip install viser)"
        ) from None
    return LiveView(host, port)


@dataclass
class _Slot:
    take: Take
    frame: OutputFrame
    at: float  # when it was published


class LiveView:
    """The browser view; ``publish`` from the receive loop, the drawing in a thread."""

    def __init__(self, host: str, port: int) -> None:
        import viser

        try:
            self._server = viser.ViserServer(host=host, port=port, verbose=False)
        except OSError as e:
            raise OSError(f"--view: cannot serve on {host}:{port}: {e.strerror or e}") from e
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        # viser moves on to the next free port when the one asked for is taken
        self.url = f"http://{shown}:{self._server.get_port()}/"
        self.published = 0  # frames handed in
        self.drawn = 0  # frames drawn (the rest were replaced before their turn: dropped)
        self._lock = threading.Lock()
        self._slots: dict[int, _Slot] = {}
        self._fresh: set[int] = set()  # slots with a frame not drawn yet
        self._stats: ReceiverStats | None = None
        self._stats_at = 0.0
        self._stats_new = False
        self._stop = threading.Event()
        self._nodes: dict[int, dict[str, Any]] = {}
        self._setup_scene()
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    # -- the receive loop's side: O(frames) work under a lock, never a wait ------------------
    def publish(self, frames: list[OutputFrame], rx: StreamReceiver) -> None:
        now = time.monotonic()
        latest: dict[int, OutputFrame] = {}
        for f in frames:
            latest[f.take] = f
        stats = None
        if now - self._stats_at >= STATS_EVERY_S:
            stats, self._stats_at = rx.stats(), now
        with self._lock:
            for index, f in latest.items():
                self._slots[index] = _Slot(rx.take_of(f), f, now)
                self._fresh.add(index)
            self.published += len(frames)
            if stats is not None:
                self._stats, self._stats_new = stats, True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._server.stop()

    # -- the view's thread ----------------------------------------------------------------------
    def _setup_scene(self) -> None:
        sv = self._server
        sv.scene.set_up_direction("+y")
        sv.scene.add_grid("/ground", 20.0, 20.0, plane="xz", cell_size=0.5, section_size=1.0)
        sv.initial_camera.position = (1.0, 1.6, 5.5)
        sv.initial_camera.look_at = (1.0, 0.9, 0.0)
        sv.gui.configure_theme(control_width="large", show_share_button=False)
        legend = " ".join(
            f'<span style="color:rgb{c}">&#9679;</span> {s.name.lower()}'
            for s, c in JOINT_COLOURS.items()
        )
        sv.gui.add_html(f'<div style="font-size:0.85em;padding:0 0.5em">{legend}</div>')
        self._panel = sv.gui.add_markdown("waiting for a stream ...")

    def _run(self) -> None:
        period = 1.0 / DRAW_HZ
        while not self._stop.wait(period):
            with self._lock:
                fresh = {i: self._slots[i] for i in self._fresh}
                self._fresh = set()
                stats, self._stats_new = (self._stats if self._stats_new else None), False
                order = sorted(self._slots)
                gone = [
                    i
                    for i, s in self._slots.items()
                    if time.monotonic() - s.at > GONE_AFTER_S and i not in fresh
                ]
                for i in gone:
                    del self._slots[i]
            try:
                for i in gone:
                    self._remove(i)
                for i, slot in fresh.items():
                    self._draw(order.index(i) if i in order else 0, slot)
                    self.drawn += 1
                if stats is not None:
                    self._panel.content = panel_text(stats, self.published, self.drawn)
            except Exception:  # a client that went away mid-update: the next turn redraws
                continue

    def _draw(self, place: int, slot: _Slot) -> None:
        f, take = slot.frame, slot.take
        sk = take.config.skeleton
        at = np.array([place * SPACING_M, 0.0, 0.0])
        pts = (f.positions + at).astype(np.float32)
        colours = _PALETTE[np.clip(f.joint_status, 0, 3)]
        nodes = self._nodes.get(take.index)
        parents = np.array(sk.parents)
        child = np.flatnonzero(parents >= 0)
        segs = np.stack([pts[parents[child]], pts[child]], axis=1)
        label = take.config.performer or f"session {take.session:08x}"
        head = pts[:, 1].max() + 0.25
        if nodes is None:
            scene = self._server.scene
            base = f"/performers/{take.index}"
            nodes = self._nodes[take.index] = {
                "bones": scene.add_line_segments(f"{base}/bones", segs, _BONES, thickness=0.025),
                "joints": scene.add_point_cloud(
                    f"{base}/joints",
                    pts,
                    colours,
                    point_size=JOINT_SIZE_M,
                    point_shape="circle",
                    point_shading="flat",
                ),
                "label": scene.add_label(
                    f"{base}/label",
                    label,
                    position=(float(pts[0, 0]), float(head), float(pts[0, 2])),
                    anchor="bottom-center",
                ),
            }
            return
        nodes["bones"].points = segs
        nodes["joints"].points = pts
        nodes["joints"].colors = colours
        nodes["label"].position = (float(pts[0, 0]), float(head), float(pts[0, 2]))

    def _remove(self, index: int) -> None:
        for handle in self._nodes.pop(index, {}).values():
            handle.remove()


def panel_text(st: ReceiverStats, published: int, drawn: int) -> str:
    """The panel: one row per take that is playing (the figures of its session)."""
    rows = [
        "| performer | frames | lost | recovered | decode ms p50/p99 | misses | latency |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for t in st.takes:
        if t.ended_at is not None or t.frames == 0:
            continue
        rows.append(
            f"| {_cell(t.performer or t.session)} | {t.frames} | "
            f"{100 * (1 - t.keys_received_share):.1f}% | {100 * t.keys_recovered_share:.1f}% | "
            f"{t.frame_ms_p50:.2f}/{t.frame_ms_p99:.2f} | {t.deadline_misses} | "
            f"{t.latency_s:.2f}s |"
        )
    loss = 100 * (1 - st.keys_received_share) if st.frames else 0.0
    return "\n".join(
        [
            f"**{st.live_sessions} live**, {st.frames} frames, keys lost {loss:.1f} %, "
            f"recovered {100 * st.keys_recovered_share:.1f} %, decode p50 "
            f"{st.frame_ms_p50:.2f} / p99 {st.frame_ms_p99:.2f} ms, deadline misses "
            f"{st.deadline_misses}",
            "",
            *rows,
            "",
            f"view: {drawn} frames drawn, {max(0, published - drawn)} dropped",
        ]
    )


def _cell(text: str) -> str:
    """A performer name (any printable text from the link) safe in a markdown table."""
    return "".join(c if c.isalnum() or c in " ._-" else "_" for c in text)[:64]
