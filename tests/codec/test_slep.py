"""The slep strategy: zfec parity over each block's rc syndromes (a coarse and a fine
layer), the receiver computing the syndromes of the keys that arrived, the rebuilt ones
decoded with the estimates; FEC packets parsed like every other packet."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from codec.errors import ConfigError
from codec.skeleton import Motion
from codec.stream import JointStatus, StreamConfig, StreamDecoder, StreamEncoder
from codec.stream.config import FIXED16
from codec.stream.encoder import key_syndromes, pack_values
from codec.wire import FEC_HEAD, FecShare, Packet, PacketType
from node.sources import load_motion
from sim.channel import TraceReplay, parse_loss
from sim.experiment import evaluate, simulate_stream
from sim.genie import Recorder, _slep_restored, expected_keys, genie_mpjpe

FLIP = load_motion("builtin:flip", fps=30)


def _slep(motion: Motion = FLIP, **kw: object) -> StreamConfig:
    base: dict[str, object] = {
        "strategy": "slep",
        "representation": "positions",
        "interleaver": "spread",
        "window": 15,
        "offsets": (),
        "syndrome_code": "rc",
        "syndrome_bits": 16,
        "quantizer": FIXED16,
        "angle_quantizer": FIXED16,
        "fec_parity": 200,
        "fine_parity": 100,
    }
    return StreamConfig(skeleton=motion.skeleton, **{**base, **kw})  # type: ignore[arg-type]


def _stream(cfg: StreamConfig, motion: Motion = FLIP) -> tuple[list[bytes], list[float]]:
    keys = cfg.layout.keys_from_motion(motion)
    enc = StreamEncoder(cfg, session_id=7)
    out: list[bytes] = []
    times: list[float] = []
    for t in range(motion.n_frames):
        for p in enc.push(keys[t]):
            out.append(p)
            times.append(t / cfg.fps)
    for i, tick in enumerate(enc.flush_ticks()):
        for p in tick:
            out.append(p)
            times.append((motion.n_frames + i) / cfg.fps)
    return out, times


def _lose(pk: list[bytes], which: object) -> TraceReplay:
    lost = np.array([bool(which(i, Packet.parse(p))) for i, p in enumerate(pk)])  # type: ignore[operator]
    return TraceReplay(lost)


def _frame_of(p: Packet) -> int | None:
    return int.from_bytes(p.payload[1:3], "little") if p.kind == PacketType.DATA else None


def test_config_checks_layers_and_wire_form() -> None:
    cfg = _slep()
    assert cfg.slep_slices == 3 and cfg.coarse_slices == 2 and cfg.n_slots == 3
    assert cfg.fec_layout.unit == 4 and cfg.fine_layout.unit == 2
    assert StreamConfig.from_bytes(cfg.to_bytes()).to_dict() == cfg.to_dict()
    one = _slep(syndrome_bits=32, fine_parity=0)
    assert "fine_parity" not in one.to_dict() and one.n_slots == 2
    assert _slep(offsets=(3,)).n_slots == 4  # a description at 3, then the block's slices
    with pytest.raises(ConfigError, match="slep sends rc syndromes"):
        _slep(syndrome_code="ldpc")
    with pytest.raises(ConfigError, match="fine_parity applies to strategy slep"):
        _slep(syndrome_bits=48)  # one slice: no fine layer
    with pytest.raises(ConfigError, match="fine_parity applies to strategy slep"):
        _slep(strategy="fec", fine_parity=50, syndrome_code="ldpc")
    with pytest.raises(ConfigError, match="exceed the mother code's 8 slices"):
        _slep(syndrome_bits=8, offsets=(1, 2, 3))
    with pytest.raises(ConfigError, match="fec_parity must be in"):
        _slep(fec_parity=0)
    d = cfg.to_dict()
    for bad in (0, 401, "7"):
        with pytest.raises(ConfigError, match="fine_parity"):
            StreamConfig.from_dict({**d, "fine_parity": bad})


def test_no_loss_is_exact_and_sends_both_layers() -> None:
    cfg = _slep()
    pk, _ = _stream(cfg)
    kinds = [Packet.parse(p).kind for p in pk]
    n_blocks = -(-FLIP.n_frames // 15)
    parity = cfg.fec_layout.n_parity + cfg.fine_layout.n_parity
    assert kinds.count(PacketType.FEC) == n_blocks * parity
    assert max(map(len, pk)) <= cfg.max_packet_size
    # the bytes a frame costs on the wire are what the config says, parity included
    assert sum(map(len, pk)) == pytest.approx(cfg.bytes_per_frame * n_blocks * 15, rel=0.01)
    run = simulate_stream(FLIP, cfg, parse_loss("none"))
    assert np.all(run.key_status == JointStatus.RECEIVED)


def test_the_receiver_computes_the_syndromes_the_encoder_sent() -> None:
    cfg = _slep(offsets=(2,))
    keys = cfg.layout.keys_from_motion(FLIP)
    for t in (0, 17, 40):
        _, bits = pack_values(cfg, keys[t])
        sent = cfg.mother.packed_syndromes(bits)[:, 1:]  # the block's slices: after slot 0
        vals = expected_keys(cfg, keys[t : t + 1])[0]
        ids = np.arange(cfg.n_keys, dtype=np.int64)
        assert np.array_equal(key_syndromes(cfg, ids, vals), sent)


def _teleported(frame: int, by: float) -> Motion:
    """FLIP with its root moved ``by`` metres at one frame: an estimate a metre off."""
    tr = FLIP.translations.copy()
    tr[frame, 0, 0] += by
    return dataclasses.replace(FLIP, translations=tr, euler=None)


def test_both_layers_make_a_lost_key_exact_whatever_its_estimate() -> None:
    """Frame 20 jumps a metre and its packets are lost: interpolation is a metre off, but
    the coarse and fine layers together pin every key down."""
    motion = _teleported(20, 1.0)
    cfg = _slep(motion)
    pk, _ = _stream(cfg, motion)
    run = simulate_stream(motion, cfg, _lose(pk, lambda i, p: _frame_of(p) == 20))
    assert np.all(run.key_status[20] == JointStatus.RECOVERED)
    truth = expected_keys(cfg, cfg.layout.keys_from_motion(motion))
    assert np.array_equal(run.keys, truth[run.frame_index])


def test_the_coarse_layer_alone_decodes_with_the_estimate() -> None:
    """One layer of 32 of 48 bits, every third data packet lost on a smooth motion: the
    estimates pick the right solution; nothing wrong is accepted."""
    cfg = _slep(syndrome_bits=32, fine_parity=0, fec_parity=250)
    pk, _ = _stream(cfg)
    data = [i for i, p in enumerate(pk) if Packet.parse(p).kind == PacketType.DATA]
    gone = set(data[::3])
    run = simulate_stream(FLIP, cfg, _lose(pk, lambda i, p: i in gone))
    rec = run.key_status == JointStatus.RECOVERED
    assert rec.sum() == len(gone) * cfg.n_keys  # (FLIP's 26 keys: one packet a frame)
    truth = expected_keys(cfg, cfg.layout.keys_from_motion(FLIP))[run.frame_index]
    assert np.array_equal(run.keys[rec], truth[rec])


def test_a_block_short_of_shares_is_interpolated() -> None:
    cfg = _slep(fec_parity=20, fine_parity=20)
    pk, _ = _stream(cfg)
    loss = _lose(pk, lambda i, p: p.kind == PacketType.FEC or i % 5 < 3)
    run = simulate_stream(FLIP, cfg, loss)
    st = run.key_status
    assert not (st == JointStatus.RECOVERED).any()
    assert (st == JointStatus.INTERPOLATED).any() and (st == JointStatus.RECEIVED).any()


def test_slep_beats_its_fec_at_equal_bytes_on_a_bursty_channel() -> None:
    """What the syndromes buy: a lost key needs 32 bits of help, not its whole fragment,
    so the same bytes of parity rebuild more of a block than fec's."""
    cfg = _slep()
    fec = cfg.replace(strategy="fec", syndrome_code="ldpc", fine_parity=0, fec_parity=10)
    while fec.replace(fec_parity=fec.fec_parity + 1).bytes_per_frame <= cfg.bytes_per_frame:
        fec = fec.replace(fec_parity=fec.fec_parity + 1)
    assert fec.bytes_per_frame <= cfg.bytes_per_frame
    mm = {
        c.strategy: np.mean(
            [
                evaluate(simulate_stream(FLIP, c, parse_loss("ge:0.3,5", s)), FLIP).mpjpe_mm
                for s in (1, 2, 3)
            ]
        )
        for c in (cfg, fec)
    }
    assert mm["slep"] < 0.5 * mm["fec"]  # (0.34 against 2.96 mm when written)


def test_hostile_fec_packets_never_crash_or_corrupt() -> None:
    """Truncated, misplaced, out-of-range and forged-layer parity: refused; the genuine
    stream still decodes exactly."""
    cfg = _slep()
    pk, times = _stream(cfg)
    dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
    n_parity = cfg.fec_layout.n_parity + cfg.fine_layout.n_parity
    out = []
    for p, at in zip(pk, times):
        pkt = Packet.parse(p)
        if pkt.kind == PacketType.FEC:
            bt, index = FEC_HEAD.unpack_from(pkt.payload)
            data = pkt.payload[FEC_HEAD.size :]
            for f in (
                FecShare(bt + 1, index, data),  # not a block start
                FecShare(bt + 15 * 40, index, data),  # far ahead
                FecShare(bt, n_parity, data),  # past the fine layer
            ):
                assert not dec.push(Packet(pkt.header, f.pack()).pack(), at)
            # a coarse share sized as a fine one and the other way round
            other = cfg.fine_layout.share_size if index < cfg.fec_layout.n_parity else 0
            size = other or cfg.fec_layout.share_size
            assert not dec.push(
                Packet(pkt.header, FecShare(bt, index, bytes(size)).pack()).pack(), at
            )
            for n in range(0, len(p), 7):
                assert not dec.push(p[:n], at)
        dec.push(p, at)
        out += dec.pop(at)
    out += dec.flush(FLIP.n_frames)
    truth = expected_keys(cfg, cfg.layout.keys_from_motion(FLIP))
    assert np.array_equal(np.array([o.keys for o in out]), truth[: len(out)])
    assert dec.stats.packets_rejected > 0


def test_forged_parity_never_crashes_and_plays_every_frame() -> None:
    """Random parity for a block whose data is half lost: the rebuilt syndromes are junk;
    the decoder plays every frame, and keys it rejects are interpolated."""
    cfg = _slep()
    pk, times = _stream(cfg)
    rng = np.random.default_rng(5)
    dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
    out = []
    n_data = 0
    for p, at in zip(pk, times):
        pkt = Packet.parse(p)
        if pkt.kind == PacketType.FEC:
            bt, index = FEC_HEAD.unpack_from(pkt.payload)
            junk = rng.integers(0, 256, len(pkt.payload) - FEC_HEAD.size, dtype=np.uint8)
            dec.push(Packet(pkt.header, FecShare(bt, index, junk.tobytes()).pack()).pack(), at)
        else:
            n_data += 1
            if n_data % 2:
                dec.push(p, at)
        out += dec.pop(at)
    out += dec.flush(FLIP.n_frames)
    assert len(out) == FLIP.n_frames
    assert all(np.isfinite(o.positions).all() for o in out)


def test_the_genie_restores_what_the_parity_can_rebuild() -> None:
    cfg = _slep(fec_parity=20, fine_parity=20)
    keys = cfg.layout.keys_from_motion(FLIP)
    enc = StreamEncoder(cfg, session_id=1)
    ticks = [enc.push(keys[t]) for t in range(FLIP.n_frames)] + enc.flush_ticks()
    flat = [Packet.parse(p) for tick in ticks for p in tick]
    # frame 5's packet lost: the block's parity is enough to rebuild it
    one = [_frame_of(p) == 5 for p in flat]
    assert (5, 0) in _slep_restored(cfg, ticks, one)
    # ... unless the block's coarse parity was lost too
    both = [_frame_of(p) == 5 or p.kind == PacketType.FEC for p in flat]
    assert (5, 0) not in _slep_restored(cfg, ticks, both)
    # with nothing lost the genie is the run
    rec = Recorder(parse_loss("none"))
    run = simulate_stream(FLIP, cfg, rec)
    assert genie_mpjpe(FLIP, cfg, rec, run) == pytest.approx(evaluate(run, FLIP).mpjpe_mm)
