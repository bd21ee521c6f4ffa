"""The fec baseline: zfec parity packets over each interleaving block, rebuilt DATA packets
pushed through the decoder's one path, and FEC packets parsed like every other packet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from codec.errors import ConfigError, FragmentError
from codec.stream import (
    JointStatus,
    StreamConfig,
    StreamDecoder,
    StreamEncoder,
    StreamReceiver,
    preset,
)
from codec.stream.config import FIXED16
from codec.stream.decoder import OutputFrame
from codec.stream.fec import MAX_SHARES, FecLayout
from codec.wire import (
    FEC_HEAD,
    FecShare,
    Packet,
    PacketHeader,
    PacketType,
    fec_last_frames,
    fec_mark,
)
from node.sources import load_motion
from sim.channel import TraceReplay, parse_loss
from sim.experiment import evaluate, simulate_stream
from sim.genie import expected_keys

FLIP = load_motion("builtin:flip", fps=30)


def _fec(**kw: object) -> StreamConfig:
    base: dict[str, object] = {
        "strategy": "fec",
        "representation": "positions",
        "interleaver": "spread",
        "window": 15,
        "quantizer": FIXED16,
        "fec_parity": 100,
    }
    return StreamConfig(skeleton=FLIP.skeleton, **{**base, **kw})  # type: ignore[arg-type]


def _stream(cfg: StreamConfig, drop: object = None) -> tuple[list[bytes], list[float]]:
    """Every packet the encoder sends for FLIP, with its send time."""
    keys = cfg.layout.keys_from_motion(FLIP)
    enc = StreamEncoder(cfg, session_id=7)
    out: list[bytes] = []
    times: list[float] = []
    for t in range(FLIP.n_frames):
        for p in enc.push(keys[t]):
            out.append(p)
            times.append(t / cfg.fps)
    for i, tick in enumerate(enc.flush_ticks()):
        for p in tick:
            out.append(p)
            times.append((FLIP.n_frames + i) / cfg.fps)
    return out, times


def test_layout_groups_shares_and_spreads_parity() -> None:
    lay = FecLayout(150, 1, 35, 35, 9, 133)
    assert lay.n_data == 150 and lay.n_parity == 200 and lay.groups == 2
    for g in range(lay.groups):
        assert lay.group_m(g) <= MAX_SHARES
    # every share has one (group, zfec number), and the numbers of a group are 0..m-1
    seen: dict[int, set[int]] = {}
    for j in range(lay.n_data + lay.n_parity):
        g, num = lay.share_of(j)
        assert num not in seen.setdefault(g, set())
        seen[g].add(num)
    for g, nums in seen.items():
        assert nums == set(range(lay.group_m(g)))
    # each parity share goes out exactly once over the block's send positions
    sent = [q for pos in range(lay.window) for q in lay.parity_at(pos)]
    assert sent == list(range(lay.n_parity))


def test_config_checks_and_wire_form() -> None:
    cfg = _fec()
    back = StreamConfig.from_bytes(cfg.to_bytes())
    assert back.fec_parity == 100 and back.config_hash == cfg.config_hash
    assert "fec_parity" not in preset("default", FLIP.skeleton).to_dict()  # left out at 0
    lay = cfg.fec_layout
    data = cfg.n_keys * cfg.fragment_size + cfg.packets_per_frame * 14
    assert cfg.bytes_per_frame == data + -(-lay.n_parity * lay.parity_packet_size // 15)
    with pytest.raises(ConfigError, match="fec_parity must be in"):
        _fec(fec_parity=0)
    with pytest.raises(ConfigError, match="fec_parity must be in"):
        _fec(fec_parity=401)
    with pytest.raises(ConfigError, match="exceeds 2048 shares"):
        _fec(window=600, fec_parity=400)
    with pytest.raises(ConfigError, match="applies to strategy fec only"):
        preset("default", FLIP.skeleton, fec_parity=10)
    d = cfg.to_dict()
    d["fec_parity"] = 0
    with pytest.raises(ConfigError, match="fec_parity"):
        StreamConfig.from_dict(d)
    # a parity packet carries a whole data payload and its head: both fit the packet size
    small = _fec(max_packet_size=80)
    assert small.fec_layout.parity_packet_size <= 80 and small.packets_per_frame > 1


def test_no_loss_is_exact_and_sends_the_parity() -> None:
    cfg = _fec()
    pk, _ = _stream(cfg)
    kinds = [Packet.parse(p).kind for p in pk]
    n_blocks = -(-FLIP.n_frames // 15)
    # (the stream ends with a block: its first parity left with the last frame, unmarked,
    # and goes again marked after it: codec.stream.encoder)
    again = len(cfg.fec_layout.parity_at(0)) if FLIP.n_frames % 15 == 0 else 0
    assert kinds.count(PacketType.FEC) == n_blocks * cfg.fec_layout.n_parity + again
    assert max(map(len, pk)) <= cfg.max_packet_size
    run = simulate_stream(FLIP, cfg, parse_loss("none"))
    assert np.all(run.key_status == JointStatus.RECEIVED)


def _decode_without(
    cfg: StreamConfig, pk: list[bytes], times: list[float], gone: set[int], margin_s: float = 0.0
) -> tuple[StreamDecoder, list[OutputFrame]]:
    """FLIP's packets but those ``gone`` through one decoder at their send times: it and
    every frame it played."""
    dec = StreamDecoder(cfg, session_id=7, margin_s=margin_s, start_frame=0)
    out = []
    for i, (p, at) in enumerate(zip(pk, times)):
        if i not in gone:
            dec.push(p, at)
        out += dec.pop(at)
    out += dec.flush(FLIP.n_frames)
    return dec, out


def _lose(pk: list[bytes], which: object) -> TraceReplay:
    lost = np.array([bool(which(i, Packet.parse(p))) for i, p in enumerate(pk)])  # type: ignore[operator]
    return TraceReplay(lost)


def test_lost_data_packets_are_rebuilt_exactly() -> None:
    """Half the data packets of every block lost, and no parity: every key comes back
    exact, as RECOVERED, through the decoder's own path."""
    cfg = _fec()
    pk, _ = _stream(cfg)
    data = [i for i, p in enumerate(pk) if Packet.parse(p).kind == PacketType.DATA]
    gone = set(data[1::2])
    loss = _lose(pk, lambda i, p: i in gone)
    run = simulate_stream(FLIP, cfg, loss)
    rec = run.key_status == JointStatus.RECOVERED
    assert rec.any() and not (run.key_status >= JointStatus.INTERPOLATED).any()
    truth = expected_keys(cfg, cfg.layout.keys_from_motion(FLIP))
    assert np.array_equal(run.keys, truth[run.frame_index])
    assert evaluate(run, FLIP).exact_share == 1.0


def test_parity_before_the_first_data_packet_waits_for_it() -> None:
    """Frame 0's data lost: its block's parity comes before any data packet places the block,
    and is kept until one does (it was refused, and frame 0 held the rest pose)."""
    cfg = _fec(window=2, interleaver="none", fec_parity=50)  # one share, sent with frame 0
    pk, _ = _stream(cfg)
    kinds = [(Packet.parse(p).kind, Packet.parse(p).payload[1:3]) for p in pk]
    first_data = next(i for i, (k, t) in enumerate(kinds) if k == PacketType.DATA and t != b"\0\0")
    assert any(k == PacketType.FEC for k, _ in kinds[:first_data])  # the case this is about
    loss = _lose(pk, lambda i, p: p.kind == PacketType.DATA and p.payload[1:3] == b"\0\0")
    run = simulate_stream(FLIP, cfg, loss)
    assert np.all(run.key_status[0] == JointStatus.RECOVERED)
    truth = expected_keys(cfg, cfg.layout.keys_from_motion(FLIP))
    assert np.array_equal(run.keys, truth[run.frame_index])


def test_blocks_rebuilt_from_waiting_parity_are_recovered_keys() -> None:
    """The first two blocks' data all lost: their parity waited for the first data packet,
    and every key they rebuild plays as RECOVERED (a rebuild inside another one left the
    rest marked RECEIVED), each counted as lost once."""
    cfg = _fec(fec_parity=100)
    pk, times = _stream(cfg)
    data = [i for i, p in enumerate(pk) if Packet.parse(p).kind == PacketType.DATA]
    early = {i for i in data if int.from_bytes(Packet.parse(pk[i]).payload[1:3], "little") < 30}
    rx, out = _decode_without(cfg, pk, times, early)
    status = np.array([o.key_status for o in out])
    assert np.all(status[:30] == JointStatus.RECOVERED)
    assert rx.stats.keys_lost == rx.stats.keys_recovered == 30 * cfg.n_keys
    truth = expected_keys(cfg, cfg.layout.keys_from_motion(FLIP))
    assert np.array_equal(np.array([o.keys for o in out]), truth[: len(out)])


def test_parity_waiting_for_data_is_bounded() -> None:
    """A flood of FEC packets before any data keeps two blocks' parity at most, and the
    genuine stream after it still decodes exactly."""
    cfg = _fec()
    pk, times = _stream(cfg)
    dec = StreamDecoder(cfg, session_id=7, margin_s=0.0, start_frame=0)  # (a receive session's)
    fec = next(p for p in pk if Packet.parse(p).kind == PacketType.FEC)
    pkt = Packet.parse(fec)
    for bad in (pkt.payload[:-1], pkt.payload[:2] + b"\xff\xff" + pkt.payload[4:]):
        assert not dec.push(Packet(pkt.header, bad).pack(), 0.0)  # checked before it waits
    assert not dec._parity_waiting and dec.stats.packets_rejected == 2
    kept = [dec.push(fec, 0.0) for _ in range(10 * cfg.fec_layout.n_parity)]
    assert sum(kept) == len(dec._parity_waiting) == 2 * cfg.fec_layout.n_parity
    assert not any(kept[2 * cfg.fec_layout.n_parity :])  # the first are kept, not the last
    out = []
    for p, at in zip(pk, times):
        dec.push(p, at)
        out += dec.pop(at)
    out += dec.flush(FLIP.n_frames)
    assert not dec._parity_waiting
    truth = expected_keys(cfg, cfg.layout.keys_from_motion(FLIP))
    assert np.array_equal(np.array([o.keys for o in out]), truth[: len(out)])


def test_too_few_shares_keep_what_arrived_and_interpolate() -> None:
    cfg = _fec(fec_parity=20)
    pk, _ = _stream(cfg)
    # 60 % of the data and all parity lost: no group can be rebuilt
    loss = _lose(pk, lambda i, p: p.kind == PacketType.FEC or i % 5 < 3)
    run = simulate_stream(FLIP, cfg, loss)
    st = run.key_status
    assert not (st == JointStatus.RECOVERED).any()
    assert (st == JointStatus.INTERPOLATED).any() and (st == JointStatus.RECEIVED).any()


def test_fec_beats_no_parity_on_a_bursty_channel() -> None:
    cfg = _fec(fec_parity=120)
    plain = cfg.replace(strategy="interleaved", fec_parity=0)
    fec_mm = np.mean(
        [
            evaluate(simulate_stream(FLIP, cfg, parse_loss("ge:0.3,3", s)), FLIP).mpjpe_mm
            for s in (1, 2, 3)
        ]
    )
    plain_mm = np.mean(
        [
            evaluate(simulate_stream(FLIP, plain, parse_loss("ge:0.3,3", s)), FLIP).mpjpe_mm
            for s in (1, 2, 3)
        ]
    )
    assert fec_mm < 0.5 * plain_mm


def test_share_parse_every_length_and_field() -> None:
    sh = FecShare(30, 4, bytes(range(20)))
    assert FecShare.parse(sh.pack(), 20, 5) == sh
    raw = sh.pack()
    for n in range(len(raw) + 2):
        if n != len(raw):
            with pytest.raises(FragmentError, match="fec packet payload is"):
                FecShare.parse((raw + b"\0\0")[:n], 20, 5)
    with pytest.raises(FragmentError, match="parity index 4 is out of range"):
        FecShare.parse(raw, 20, 4)
    head = PacketHeader(PacketType.FEC, 1, 2, 0, 0).pack()
    assert PacketHeader.parse(head).kind == PacketType.FEC
    # count and mask say the stream's last block has that many frames (the mask the high
    # byte; checked against the config's window by the decoder: test_stream_end)
    got = PacketHeader.parse(PacketHeader(PacketType.FEC, 1, 2, 0, 3).pack())
    assert fec_last_frames(got) == 3
    got = PacketHeader.parse(PacketHeader(PacketType.FEC, 1, 2, 0, 44, 1).pack())
    assert fec_last_frames(got) == 300 and fec_mark(300) == (44, 1)
    with pytest.raises(FragmentError, match="cannot be marked"):
        fec_mark(1 << 16)


def test_hostile_fec_packets_never_crash_or_corrupt() -> None:
    """Truncated, flipped, misplaced and forged parity: refused or harmless; the genuine
    stream still decodes exactly."""
    cfg = _fec()
    pk, times = _stream(cfg)
    dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
    rng = np.random.default_rng(3)
    lay = cfg.fec_layout
    out = []
    for p, at in zip(pk, times):
        pkt = Packet.parse(p)
        if pkt.kind == PacketType.FEC:
            share = FecShare.parse(pkt.payload, lay.share_size, lay.n_parity)
            forged = [
                FecShare(share.block_time + 1, share.index, share.data),  # not a block start
                FecShare(share.block_time + 15 * 40, share.index, share.data),  # far ahead
                FecShare(
                    share.block_time,
                    share.index,
                    bytes(rng.integers(0, 256, lay.share_size, dtype=np.uint8)),
                ),
            ]
            for f in forged[:2]:
                bad = Packet(pkt.header, f.pack()).pack()
                assert not dec.push(bad, at)
            for n in range(0, len(p), 7):
                assert not dec.push(p[:n], at)
            dec.push(Packet(pkt.header, pkt.payload[: FEC_HEAD.size + 3]).pack(), at)
        dec.push(p, at)
        out += dec.pop(at)
    out += dec.flush(FLIP.n_frames)
    truth = expected_keys(cfg, cfg.layout.keys_from_motion(FLIP))
    assert np.array_equal(np.array([o.keys for o in out]), truth[: len(out)])
    assert dec.stats.packets_rejected > 0


def test_forged_shares_cannot_inject_misplaced_packets() -> None:
    """Random parity for a block whose data is half lost: whatever zfec rebuilds from it is
    refused unless it is a well-formed packet of the right frame and part."""
    cfg = _fec()
    pk, times = _stream(cfg)
    lay = cfg.fec_layout
    rng = np.random.default_rng(5)
    dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
    out = []
    n_data = 0
    for p, at in zip(pk, times):
        pkt = Packet.parse(p)
        if pkt.kind == PacketType.FEC:
            share = FecShare.parse(pkt.payload, lay.share_size, lay.n_parity)
            junk = bytes(rng.integers(0, 256, lay.share_size, dtype=np.uint8))
            dec.push(
                Packet(pkt.header, FecShare(share.block_time, share.index, junk).pack()).pack(), at
            )
        else:
            n_data += 1
            if n_data % 2:
                dec.push(p, at)
        out += dec.pop(at)
    out += dec.flush(FLIP.n_frames)
    assert len(out) == FLIP.n_frames
    assert dec._fec is not None and dec._fec.rejected > 0


def test_fec_presets_match_their_class(data_dir: Path) -> None:
    """Each -fec and -copy preset has at least its syndrome preset's bytes and delay, and
    stays within the class, on the evaluation clips' skeletons."""
    limit = {"default": 300, "interactive": 30, "live": 4}
    for clip in ("07_05-walk.amc", "131_04-dance.amc", "85_14-neo.bvh"):
        sk = load_motion(str(data_dir / clip), fps=30).skeleton
        for cls in limit:
            ref = preset(cls, sk)
            for kind in ("copy", "fec"):
                b = preset(f"{cls}-{kind}", sk)
                assert b.bytes_per_frame >= ref.bytes_per_frame
                assert b.latency_frames <= limit[cls]
                # fec: a block is whole frames and its delay 2 D_I - 1 is odd, so the
                # longest within the class is its largest odd number of frames (default:
                # 299 against default's 300; live: 3 against 4)
                longest = limit[cls] - 1 + limit[cls] % 2 if kind == "fec" else limit[cls]
                assert b.latency_frames >= min(ref.latency_frames, longest)
                assert (b.quantizer, b.angle_quantizer) == (ref.quantizer, ref.angle_quantizer)


@pytest.mark.parametrize("margin_s", [0.0, 0.1, 0.5])
def test_short_blocks_rebuild_behind_a_playout_margin(margin_s: float) -> None:
    """`live-fec`'s 2-frame blocks arrive up to the latency and the playout margin ahead of
    the frame playing: a receiver with `recv`'s default margin (100 ms) refused nearly
    every share as outside the playout window (the sim has no margin), and rebuilt nothing.
    Every other data packet lost, every key comes back exact."""
    cfg = preset("live-fec", FLIP.skeleton)
    pk, times = _stream(cfg)
    data = [i for i, p in enumerate(pk) if Packet.parse(p).kind == PacketType.DATA]
    gone = set(data[1::2])
    dec, out = _decode_without(cfg, pk, times, gone, margin_s)
    status = np.array([o.key_status for o in out])
    assert not dec.stats.rejected, dict(dec.stats.rejected)
    assert len(status) == FLIP.n_frames and (status == JointStatus.RECOVERED).any()
    assert not (status >= JointStatus.INTERPOLATED).any()


@pytest.mark.parametrize("margin_s", [0.1, 0.5, 1.0, 5.0])
def test_blocks_rebuilt_at_their_deadline_behind_a_long_margin(margin_s: float) -> None:
    """Every packet at a block's last send position lost, so a frame comes back only when
    its block is due (FecBlocks.due): with a long playout margin more blocks are in flight
    than the receiver kept, and the block about to play was evicted first (the review's
    `live-fec` at 0.5 s rebuilt 8 of 150 such frames). Every frame comes back exact."""
    cfg = preset("live-fec", FLIP.skeleton)
    pk, times = _stream(cfg)
    w = cfg.schedule.window
    last = {int(cfg.schedule.perm[w - 1])}
    gone = {
        i
        for i, p in enumerate(pk)
        if (q := Packet.parse(p)).kind == PacketType.DATA
        and int.from_bytes(q.payload[1:3], "little") % w in last
    }
    assert len(gone) >= FLIP.n_frames // w
    _, out = _decode_without(cfg, pk, times, gone, margin_s)
    status = np.array([o.key_status for o in out])
    assert len(out) == FLIP.n_frames and not (status >= JointStatus.INTERPOLATED).any()


@pytest.mark.parametrize("name", ["live-copy", "live", "live-fec"])
def test_a_long_margin_plays_every_frame(name: str) -> None:
    """The decoder's ring holds what arrives the latency and the margin ahead: sized for the
    latency alone, a 1-s margin left `live-copy`'s frames 28-30, 58-59, ... too far ahead,
    and they never played. A margin outside [0, 5] s is refused."""
    cfg = preset(name, FLIP.skeleton)
    pk, times = _stream(cfg)
    for margin_s in (1.0, 5.0):
        dec, out = _decode_without(cfg, pk, times, set(), margin_s)
        assert [o.index for o in out] == list(range(FLIP.n_frames))
        assert dec.stats.too_far == 0
    for bad in (-0.1, 5.1, float("nan")):
        with pytest.raises(ConfigError, match="playout margin"):
            StreamDecoder(cfg, margin_s=bad)
        with pytest.raises(ConfigError, match="playout margin"):
            StreamReceiver(margin_s=bad)
