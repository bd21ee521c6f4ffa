"""Cold start of the receive path: time to the first decoded frame with numba's cache empty
(a fresh install) and filled (every later start), and a check that no kernel compiles once
frames are playing.

    python scripts/cold_start.py [--json FILE] [--presets default,paper,...]

Two measurements, each run twice in fresh processes: once with ``NUMBA_CACHE_DIR`` set to
an empty temporary folder ("cold": numba compiles every kernel) and once more with the same
folder ("warm": numba loads them).

1. ``mocap-node recv`` as a user runs it, on UDP loopback: the time from launching it to
   its ready file (imports and ``StreamReceiver.warm_up``, the part the cache changes), then
   ``mocap-node send builtin:walk --preset interactive`` is launched and the receiver's
   ``first_frame_s`` (from its stats JSON; counted from the ready point) says when the first
   frame played: the sender's own start plus the stream's latency.
2. In one process, with a listener on numba's compile events: the receive session warmed
   as ``recv`` warms it, then one stream per preset through a lossy channel, frame by
   frame as the simulator drives it. Every compile is attributed to its phase: the
   receiver's warm-up, the building of a stream's decoder (when its config arrives, before
   any of its frames is due), or playout (a compile there would stall a frame: there must
   be none). The first frames' decode times are set beside the later ones'.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_PRESETS = "simple,interleaved,paper,duplicate,default,equal-delay,radio,interactive"


def _child(presets: list[str]) -> dict[str, object]:
    """Part 2, run inside a fresh interpreter (see the module docstring)."""
    t0 = time.perf_counter()
    from numba.core import event

    phase = ["import"]
    compiles: list[dict[str, object]] = []

    class _Listener(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            self._t = time.perf_counter()

        def on_end(self, ev: event.Event) -> None:
            d = ev.data["dispatcher"]
            name = getattr(getattr(d, "py_func", None), "__qualname__", str(d))
            compiles.append(
                {"kernel": name, "phase": phase[0], "s": round(time.perf_counter() - self._t, 4)}
            )

    event.register("numba:compile", _Listener())  # for the whole process
    import numpy as np

    from codec.stream import StreamEncoder, StreamReceiver, preset
    from node.sources import load_motion
    from sim.channel import parse_loss

    t_import = time.perf_counter() - t0
    motion = load_motion("builtin:walk", fps=30)
    phase[0] = "receiver warm-up"
    StreamReceiver.warm_up(motion.skeleton)
    t_warm = time.perf_counter() - t0
    streams = []
    for p_i, name in enumerate(presets):
        cfg = preset(name, motion.skeleton, fps=motion.fps)
        keys = cfg.layout.keys_from_motion(motion)
        rx = StreamReceiver(margin_s=0.0, start_frame=0)
        enc = StreamEncoder(cfg, session_id=100 + p_i)
        loss = parse_loss("ge:0.5,10", 7)
        phase[0] = f"{name}: decoder build"
        t_cfg = time.perf_counter()
        for pk in enc.config_packets():
            rx.handle(pk, 0.0)
        build_s = time.perf_counter() - t_cfg
        phase[0] = f"{name}: playout"
        frame_ms: list[float] = []
        first_at = None
        playout = phase[0]
        for t in range(cfg.latency_frames + 150):  # the clip looped: 150 frames play
            now = t / cfg.fps
            phase[0] = "sender (not the receive path)"
            packets = enc.push(keys[t % len(keys)])
            phase[0] = playout
            for pk in packets:
                if not loss.lost_at(now):
                    rx.handle(pk, now)
            out = rx.poll(now)
            for o in out:
                frame_ms.append(o.decode_ms)
            if out and first_at is None:
                first_at = time.perf_counter() - t_cfg
        st = rx.stats()
        ms = np.array(frame_ms)
        streams.append(
            {
                "preset": name,
                "decoder_build_s": build_s,
                "frames": len(ms),
                "keys_recovered_share": st.keys_recovered_share,
                "first_5_frames_decode_ms_max": float(ms[:5].max()) if len(ms) else None,
                "later_frames_decode_ms_p50": float(np.median(ms[5:])) if len(ms) > 5 else None,
                "later_frames_decode_ms_max": float(ms[5:].max()) if len(ms) > 5 else None,
                "compiles_in_playout": sum(1 for c in compiles if c["phase"] == phase[0]),
            }
        )
    compile_s = 0.0
    for c in compiles:
        compile_s += float(c["s"])  # type: ignore[arg-type]
    by_phase: dict[str, int] = {}
    for c in compiles:
        by_phase[str(c["phase"])] = by_phase.get(str(c["phase"]), 0) + 1
    return {
        "import_s": t_import,
        "receiver_warm_up_s": t_warm - t_import,
        "compiles": len(compiles),
        "compile_s": compile_s,
        "compiles_by_phase": by_phase,
        "late_compiles": [c for c in compiles if str(c["phase"]).endswith(": playout")],
        "streams": streams,
    }


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _recv_first_frame(env: dict[str, str], work: Path) -> dict[str, object]:
    """Part 1: ``mocap-node recv`` and ``mocap-node send`` as a user runs them."""
    port = _free_udp_port()
    link = f"udp://127.0.0.1:{port}"
    ready, stats = work / "ready.json", work / "stats.json"
    for f in (ready, stats):
        f.unlink(missing_ok=True)
    cmd = ["mocap-node", "recv", "--link", link, "--frames", "30", "--quiet"]
    cmd += ["--ready-file", str(ready), "--stats-json", str(stats)]
    t0 = time.perf_counter()
    recv = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        while not ready.exists():
            if recv.poll() is not None or time.perf_counter() - t0 > 120:
                raise RuntimeError(f"recv did not get ready: {recv.stderr.read()!r}")  # type: ignore[union-attr]
            time.sleep(0.01)
        t_ready = time.perf_counter() - t0
        t_send = time.perf_counter()
        send = subprocess.run(
            ["mocap-node", "send", "builtin:walk", "--link", link, "--preset", "interactive"]
            + ["--duration", "4", "--quiet"],
            env=env,
            capture_output=True,
            timeout=120,
        )
        recv.wait(timeout=60)
    finally:
        if recv.poll() is None:
            recv.terminate()
            recv.wait(timeout=10)
    out = json.loads(stats.read_text()) if stats.exists() else {}
    first = out.get("first_frame_s")
    return {
        "recv_ready_s": t_ready,
        "recv_first_frame_after_send_launch_s": None
        if first is None
        else first - (t_send - t0 - t_ready),
        "send_exit": send.returncode,
        "recv_exit": recv.returncode,
    }


def _interactive_latency_s() -> float:
    from codec.stream import preset
    from node.sources import load_motion

    return float(preset("interactive", load_motion("builtin:walk", fps=30).skeleton).latency_s)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", metavar="FILE", help="write the measurements as JSON")
    ap.add_argument("--presets", default=DEFAULT_PRESETS, help="comma-separated presets")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    presets = [p for p in args.presets.split(",") if p]
    if args.child:
        print(json.dumps(_child(presets)))
        return 0
    res: dict[str, object] = {"interactive_latency_s": _interactive_latency_s()}
    # one empty cache for the in-process runs, another for recv's: each is cold once
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as top:
        caches = {w: Path(top) / w for w in ("in_process", "recv")}
        for c in caches.values():
            c.mkdir()
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            child = subprocess.run(
                [sys.executable, __file__, "--child", "--presets", ",".join(presets)],
                env={**os.environ, "NUMBA_CACHE_DIR": str(caches["in_process"])},
                capture_output=True,
                text=True,
                timeout=600,
            )
            if child.returncode != 0:
                print(child.stderr, file=sys.stderr)
                return 1
            inproc = json.loads(child.stdout.splitlines()[-1])
            inproc["process_s"] = time.perf_counter() - t0
            cli = _recv_first_frame(
                {**os.environ, "NUMBA_CACHE_DIR": str(caches["recv"])}, Path(top)
            )
            res[label] = {"recv": cli, "in_process": inproc}
    for label in ("cold", "warm"):
        r = res[label]
        assert isinstance(r, dict)
        ip, cli = r["in_process"], r["recv"]
        late = sum(s["compiles_in_playout"] for s in ip["streams"])
        print(
            f"{label}: recv ready {cli['recv_ready_s']:.2f} s, first frame "
            f"{cli['recv_first_frame_after_send_launch_s']:.2f} s after `send` launched; "
            f"in process: import {ip['import_s']:.2f} s, receiver warm-up "
            f"{ip['receiver_warm_up_s']:.2f} s, {ip['compiles']} compiles "
            f"({ip['compile_s']:.1f} s), {late} in playout"
        )
        for s in ip["streams"]:
            print(
                f"  {s['preset']:12} decoder build {s['decoder_build_s'] * 1e3:7.1f} ms, "
                f"first 5 frames max {s['first_5_frames_decode_ms_max']:.2f} ms, later p50 "
                f"{s['later_frames_decode_ms_p50']:.2f} max {s['later_frames_decode_ms_max']:.2f}"
                f" ms, compiles in playout {s['compiles_in_playout']}"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
