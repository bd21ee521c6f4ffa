"""Several performers on one link: each sender's session decoded at once in its own take,
as well as alone; one stopping ends its take without touching the others."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from codec.errors import ConfigError
from codec.skeleton import Motion, positions
from codec.stream import OutputFrame, StreamConfig, StreamEncoder, StreamReceiver, preset
from node.sources import load_motion
from sim.channel import parse_loss
from sim.experiment import simulate_stream
from sim.metrics import position_metrics
from sim.synth import builtin_motion
from tests.node._procs import Nodes, free_udp_port, status_counters

PRESET = "interactive"
LOSS = "ge:0.3,5"
CLIPS = ("131_04-dance.amc", "135_06-martialArts.amc")


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[Nodes]:
    started = Nodes(tmp_path)
    yield started
    started.close()


def looped(m: Motion, n_frames: int) -> Motion:
    """``m`` repeated to ``n_frames`` frames, as ``send --loop`` sends it."""
    idx = np.arange(n_frames) % m.n_frames
    return Motion(m.skeleton, m.fps, m.rotations[idx], m.translations[idx], None, m.source)


# -- the performer name in the config ---------------------------------------------------------
def test_the_performer_name_travels_in_the_config_and_is_checked() -> None:
    sk = builtin_motion("walk", 30.0, 1.0).skeleton
    named = preset(PRESET, sk, performer="Ana Lúcia")
    assert StreamConfig.from_bytes(named.to_bytes()).performer == "Ana Lúcia"
    plain = preset(PRESET, sk)
    assert "performer" not in plain.to_dict()  # unnamed: the wire form is what it was
    assert StreamConfig.from_bytes(plain.to_bytes()).performer == ""
    for bad in ("x" * 65, "tab\there", "new\nline"):
        with pytest.raises(ConfigError, match="performer"):
            preset(PRESET, sk, performer=bad)
        d = plain.to_dict() | {"performer": bad}
        with pytest.raises(ConfigError, match="performer"):
            StreamConfig.from_dict(d)
    with pytest.raises(ConfigError, match="performer"):
        StreamConfig.from_dict(plain.to_dict() | {"performer": 7})


# -- in one process, virtual time ---------------------------------------------------------------
def _two_performers(
    a: Motion, b: Motion, stop_a: int | None, only: str = "", timeout: float | None = 2.0
) -> tuple[dict[str, list[OutputFrame]], StreamReceiver]:
    """Performers "a" and "b" on one receive session (or ``only`` one of them), each
    through its own seeded GE channel; "a" stops at frame ``stop_a``."""
    n = max(a.n_frames, b.n_frames)
    rx = StreamReceiver(margin_s=0.0, session_timeout_s=timeout)
    senders = []
    for name, m, seed in (("a", a, 1), ("b", b, 2)):
        if only and name != only:
            continue
        cfg = preset(PRESET, m.skeleton, performer=name)
        keys = cfg.layout.keys_from_motion(m)
        senders.append((cfg, StreamEncoder(cfg, session_id=seed), keys, parse_loss(LOSS, seed)))
    out: dict[str, list[OutputFrame]] = {"a": [], "b": []}
    for t in range(n):
        now = t / 30
        for cfg, enc, keys, loss in senders:
            if cfg.performer == "a" and stop_a is not None and t >= stop_a:
                continue
            for p in (enc.config_packets() if t % 15 == 0 else []) + enc.push(keys[t % len(keys)]):
                if not loss.lost():
                    rx.handle(p, now)
        for f in rx.poll(now):
            out[rx.take_of(f).performer].append(f)
    return out, rx


def test_two_performers_decode_as_each_would_alone_and_one_stopping_ends_only_its_take() -> None:
    a = looped(builtin_motion("walk", 30.0, 4.0), 600)
    b = looped(builtin_motion("flip", 30.0, 4.0), 600)
    stop_a = 300
    out, rx = _two_performers(a, b, stop_a)
    # each plays what it plays alone: every frame, and nearly always the same values. Not
    # always: the two share one decode budget per frame period, and the early pass
    # (codec.stream.decoder) completes frames in bursts, so a burst the half budget cannot
    # take is decoded a frame or two later, or at its deadline (measured in the seventh
    # session: 6 of 322 frames of "a", at most 43 mm off; none with the budget unshared).
    # Since a frame's retries are paid from its budget (thirteenth session), the half budget
    # leaves one key of "a"'s frame 252 to interpolation, 143 mm off: frame 240 is where its
    # 4-s walk starts again (a 3.7 m jump), so every estimate there bridges the jump
    for name in ("a", "b"):
        alone, _ = _two_performers(a, b, stop_a, only=name)
        assert [f.index for f in out[name]] == [f.index for f in alone[name]]
        same = [np.array_equal(x.positions, y.positions) for x, y in zip(out[name], alone[name])]
        assert np.mean(same) >= 0.97, name
        worst = max(np.abs(x.positions - y.positions).max() for x, y in zip(out[name], alone[name]))
        assert worst < 0.2, name
    st = rx.stats()
    by = {t.performer: t for t in st.takes}
    assert sorted(by) == ["a", "b"] and st.sessions == 2
    ta, tb = by["a"], by["b"]
    # "a" ended 2 s (its timeout) after its last packet that came through (a lost one is
    # never more than a few frames from its end at 30 %/5), and played every frame it sent
    assert ta.ended_at is not None and tb.ended_at is None
    assert (stop_a - 15) / 30 + 2.0 <= ta.ended_at <= (stop_a - 1) / 30 + 2.0 + 1e-9
    idx_a = [f.index for f in out["a"]]
    assert idx_a == list(range(idx_a[0], idx_a[-1] + 1)) and idx_a[-1] >= stop_a - 1
    assert len(out["b"]) >= 600 - 30  # to the end, but for its latency
    assert [t.performer for t in rx.live] == ["b"]
    assert [t.performer for t in rx.pop_ended()] == ["a"]
    # its figures: 30 % of packets lost, a share of them recovered by LDPC (the held frames
    # after it stopped, and its first block before its first config, count as not received)
    assert 0.4 < ta.keys_received_share < 0.8 and ta.keys_recovered_share > 0.1
    assert st.frames == len(out["a"]) + len(out["b"])


# -- across processes: two senders, one relay, one receiver --------------------------------------
def _sim_mpjpe(m: Motion, seeds: int = 10) -> float:
    """The simulator's MPJPE for one performer of ``m`` on the same preset and loss (the
    mean over seeds: one run's figure varies by half of it at 30 %/5)."""
    cfg = preset(PRESET, m.skeleton)
    ref = positions(m)
    errs = []
    for seed in range(1, seeds + 1):
        run = simulate_stream(m, cfg, parse_loss(LOSS, seed), carousel_every=15)
        err, *_ = position_metrics(run.positions, ref[run.frame_index])
        errs.append(err)
    return float(np.mean(errs))


def test_two_senders_through_one_lossy_relay_into_one_receiver(
    nodes: Nodes, tmp_path: Path, data_dir: Path
) -> None:
    """131_04 (the dance, 9 s) and 135_06 (the kata, its first 15 s) sent at once through one
    relay at 30 %/5 into one recv: both decoded within 1.5x of the simulator's MPJPE for one
    performer, hardly a deadline missed; the dance's session ends 2 s after its sender stops while
    the kata plays on. (Clips of hundreds of frames: a 4 s clip's MPJPE hangs on where two
    or three bursts fall, too much for a 1.5x bound on one run.)"""
    relay_port, recv_port = free_udp_port(), free_udp_port()
    recv_url, relay_url = f"udp://127.0.0.1:{recv_port}", f"udp://127.0.0.1:{relay_port}"
    timeout_s = 2.0
    rx = nodes.start(
        "recv", "--link", recv_url, "-o", f"{tmp_path / 'takes'}/",
        "--positions", str(tmp_path / "p.npz"), "--stats-json", str(tmp_path / "s.json"),
        "--session-timeout", str(timeout_s), ready=True, tty=True,
    )  # fmt: skip
    rx.wait_ready()
    relay = nodes.start(
        "relay", "--listen", relay_url, "--forward", recv_url, "--loss", LOSS, "--seed", "5",
        ready=True,
    )  # fmt: skip
    relay.wait_ready()
    senders = {}
    for name, clip, extra in (("dance", CLIPS[0], []), ("kata", CLIPS[1], ["--duration", "15"])):
        args = ["--link", relay_url, "--preset", PRESET, "--performer", name, *extra]
        senders[name] = nodes.start("send", str(data_dir / clip), *args)
    sent = {}
    for name, node in senders.items():
        said = re.search(r"sent (\d+) frames", node.finish(60))
        assert said is not None
        sent[name] = int(said.group(1))
    # both sessions end (their timeout after their last packet): no performer left
    rx.wait_until(
        lambda text: ((st := status_counters(text)) is not None and st["performers"] == 0) or None,
        "both sessions ended",
    )
    rx.interrupt()
    relay.interrupt()
    st = json.loads((tmp_path / "s.json").read_text())
    takes = {t["performer"]: t for t in st["takes"]}
    assert set(takes) == {"dance", "kata"} and st["sessions"] == 2
    # real time on a shared 2-core machine (three node processes): a frame now and then is
    # late under load (one in the third session's CI), which no test should hinge on; a
    # receiver that falls behind for good misses them by the hundred (deadlines are
    # benchmarked by `bench decode`, not here)
    assert st["deadline_misses"] <= 0.01 * st["frames"], st["takes"]
    td, tk = takes["dance"], takes["kata"]
    for t in (td, tk):  # the relay lost what it should: 30 % of the packets, in bursts
        print(f"{t['performer']}: packet loss {t['packet_loss']:.3f}, keys received "
              f"{t['keys_received_share']:.3f}, recovered "
              f"{t['keys_recovered_share']:.3f}")  # fmt: skip
        assert 0.2 < t["packet_loss"] < 0.4 and t["keys_recovered_share"] > 0.05
    # the dance's session ended after its timeout, long before the kata's, which played on
    assert td["ended_at"] is not None and tk["ended_at"] is not None
    assert tk["first_frame_at"] < td["ended_at"] < tk["ended_at"] - 3.0
    # two skeletons: two npz files, each row with its take's performer
    rows: dict[str, dict[str, np.ndarray]] = {}
    for path in (tmp_path / "p.npz", tmp_path / "p-take2.npz"):
        d = np.load(path)
        (name,) = set(d["performers"][d["take"]])
        rows[name] = {k: d[k] for k in ("frame_index", "positions")}
    assert sorted(rows) == ["dance", "kata"]
    kata_idx = rows["kata"]["frame_index"]
    assert np.all(np.diff(kata_idx) == 1)  # not a frame skipped when the dance ended
    assert kata_idx.max() >= sent["kata"] - 1
    # one BVH per performer and take
    assert sorted(p.name for p in (tmp_path / "takes").iterdir()) == [
        "dance-take1.bvh",
        "kata-take1.bvh",
    ]
    # both within 1.5x of the simulator's MPJPE for one performer on the same frames and loss
    for name, clip in (("dance", CLIPS[0]), ("kata", CLIPS[1])):
        m = load_motion(str(data_dir / clip), fps=30)
        n = sent[name]
        assert n == m.n_frames if name == "dance" else 0.8 * 15 * 30 <= n <= m.n_frames
        m = Motion(m.skeleton, m.fps, m.rotations[:n], m.translations[:n], None, m.source)
        # the frames it sent, not the held ones before its timeout
        sel = rows[name]["frame_index"] < n
        idx = rows[name]["frame_index"][sel]
        assert len(idx) >= n - 15  # all of it, but for a block before a lost config
        got, *_ = position_metrics(rows[name]["positions"][sel], positions(m)[idx])
        sim = _sim_mpjpe(m)
        print(f"{name}: MPJPE {got:.2f} mm over {len(idx)} frames; simulator {sim:.2f} mm")
        assert got <= 1.5 * sim, (name, got, sim)


def test_folder_output_one_bvh_per_performer_and_take_with_safe_names(tmp_path: Path) -> None:
    """Frames of two performers interleaved, into ``-o FOLDER/``:
    one complete BVH each, named by performer (what the link sends is made a safe file
    name), and the npz rows with each take's performer."""
    from codec.formats import read_bvh
    from node.sinks import FileRecorder, file_label

    assert file_label("../../etc/passwd", 1) == "etc_passwd"
    assert file_label("..", 0xAB) == "s000000ab" and file_label("", 0xAB) == "s000000ab"
    assert file_label("Ana Lúcia", 1) == "Ana_L_cia"
    m = builtin_motion("walk", 30.0, 3.0)
    out, rx = _two_performers(m, m, stop_a=45, timeout=0.5)
    rec = FileRecorder(f"{tmp_path / 'takes'}/", str(tmp_path / "p.npz"))
    both = sorted(out["a"] + out["b"], key=lambda f: (f.index, f.take))  # interleaved
    for i in range(0, len(both), 7):
        rec.add(both[i : i + 7], rx.take_of)
    for take in rx.pop_ended():
        rec.end_take(take)
    written = rec.close()
    names = sorted(p.name for p in (tmp_path / "takes").iterdir())
    assert names == ["a-take1.bvh", "b-take1.bvh"] and len(written) == 3
    for name in ("a", "b"):
        assert read_bvh(tmp_path / "takes" / f"{name}-take1.bvh").n_frames == len(out[name])
    d = np.load(tmp_path / "p.npz")
    per_row = d["performers"][d["take"]]
    assert (per_row == "a").sum() == len(out["a"]) and (per_row == "b").sum() == len(out["b"])
