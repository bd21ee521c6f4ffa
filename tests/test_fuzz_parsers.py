"""Property tests: every parser either accepts or raises its own error, never anything else,
and never accepts input that fails its checks. ``scripts/fuzz.py`` runs the same properties
on a million inputs."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from codec.errors import FragmentError, MotionFormatError
from codec.formats import read_amc, read_asf, read_bvh
from codec.stream import StreamConfig, StreamDecoder, StreamEncoder, StreamReceiver, preset
from codec.wire import Fragments, LeadIn, Packet, PacketHeader, PacketType
from sim.synth import builtin_motion, builtin_skeleton
from tests.codec import LEADING_RC
from transports import cobs
from transports.errors import MalformedFrame
from transports.serial import frame, unframe

CFG = preset("default", builtin_skeleton())
# the lead-in is for leading syndromes: `default`'s schedule until the fourteenth session
LEAD_CFG = preset("default", builtin_skeleton(), **LEADING_RC)
# scripts/fuzz.py raises this for its long hypothesis phase
N = int(os.environ.get("MOCAP_FUZZ_EXAMPLES", "300"))
SETTINGS = settings(
    max_examples=N, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@SETTINGS
@given(st.binary(max_size=300))
def test_packet_parser_accepts_only_valid_packets(data: bytes) -> None:
    try:
        pkt = Packet.parse(data)
    except FragmentError:
        return
    # accepted: it must re-encode to the same bytes (CRC and header were right)
    assert pkt.pack() == data


@SETTINGS
@given(
    st.integers(0, 0xFFFFFFFF), st.integers(0, 0xFFFF), st.integers(1, 40), st.binary(max_size=600)
)
def test_packet_round_trip_and_fragment_split(
    session: int, seq: int, count: int, payload: bytes
) -> None:
    head = PacketHeader(PacketType.DATA, session, seq, 0, count)
    pkt = Packet.parse(Packet(head, payload).pack())
    assert (pkt.session, pkt.seq, pkt.payload) == (session, seq, payload)
    layout = CFG.fragment_layout
    try:
        frags = Fragments.parse(pkt.payload, count, layout)
    except FragmentError:
        if len(payload) == count * layout.size:  # right size: only ids or times can be off
            raw = np.frombuffer(payload, dtype=np.uint8).reshape(count, layout.size)
            times = raw[:, 1].astype(int) | raw[:, 2].astype(int) << 8
            assert raw[:, 0].max() >= layout.n_keys or (times != times[0]).any()
        return
    assert frags.pack() == payload and len(frags.key_ids) == count


@SETTINGS
@given(st.binary(max_size=400))
def test_cobs_frames(data: bytes) -> None:
    enc = cobs.encode(data)
    assert 0 not in enc and cobs.decode(enc) == data
    try:
        body = unframe(data)
    except MalformedFrame:
        return
    assert frame(body)[1:-1] == data  # accepted only when COBS and CRC agree


@settings(max_examples=max(150, N // 2), deadline=None)
@given(st.binary(max_size=200), st.integers(0, 200))
def test_config_blob_parser(noise: bytes, cut: int) -> None:
    blob = CFG.to_bytes()
    for data in (noise, blob[:cut], blob[:cut] + noise):
        try:
            cfg = StreamConfig.from_bytes(data)
        except FragmentError:
            continue
        assert cfg.to_bytes() == data


@settings(max_examples=max(100, N // 3), deadline=None)
@given(st.lists(st.binary(min_size=1, max_size=120), max_size=30))
def test_decoder_never_raises_and_never_takes_garbage(junk: list[bytes]) -> None:
    dec = StreamDecoder(CFG, session_id=1, margin_s=0.0, start_frame=0)
    for i, d in enumerate(junk):
        assert dec.push(d, i / 30.0) is False or Packet.parse(d).session == 1
    assert np.isfinite(np.array([f.positions for f in dec.flush(5)])).all()


@settings(max_examples=max(100, N // 3), deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.integers(0, 40)), max_size=20
    )
)
def test_crafted_lead_in_packets_touch_only_the_first_frames(
    packets: list[tuple[int, int, int]],
) -> None:
    """LEAD_IN packets with a valid CRC and any lead-in index, absent mask and fragment
    count: refused unless the index is one the config allows, and never a key value, nor
    a syndrome of a frame past the config's largest offset."""
    lay = LEAD_CFG.fragment_layout
    dec = StreamDecoder(LEAD_CFG, session_id=1, margin_s=0.0, start_frame=0)
    for i, (j, absent, count) in enumerate(packets):
        n = max(count, 1)
        red = np.full((len(LEAD_CFG.offsets), n, LEAD_CFG.redundancy_bytes), 0xA5, dtype=np.uint8)
        first = i % LEAD_CFG.n_keys
        payload = LeadIn(j, first, red, absent).pack() if count else b""
        pkt = Packet(PacketHeader(PacketType.LEAD_IN, 1, i, 0, count, absent), payload)
        ok = dec.push(pkt.pack(), 0.0)
        present = [LEAD_CFG.offsets[o] for o in lay.present(absent)] if absent < 1 << 3 else []
        fits = first + count <= LEAD_CFG.n_keys
        assert ok == (count > 0 and fits and bool(present) and 1 <= j <= min(present, default=0))
    assert not dec._have.any()  # values come in DATA packets only
    sl = np.flatnonzero(dec._red_have.any(axis=(1, 2)))
    assert (dec._frame_of[sl] >= 0).all() and (dec._frame_of[sl] < LEAD_CFG.lead).all()


@settings(max_examples=max(100, N // 3), deadline=None)
@given(st.lists(st.binary(min_size=1, max_size=120), max_size=30))
def test_receive_session_never_raises_on_garbage(junk: list[bytes]) -> None:
    rx = StreamReceiver(margin_s=0.0)
    for i, d in enumerate(junk):
        rx.handle(d, i / 30.0)
        assert rx.poll(i / 30.0) == []
    st_ = rx.stats()
    assert st_.packets_received == len(junk) and st_.sessions == 0


BVH_HEAD = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n"


@settings(max_examples=max(200, N // 10), deadline=None)
@given(st.text(max_size=300), st.sampled_from(["", BVH_HEAD]))
def test_bvh_reader_raises_only_format_errors(text: str, head: str) -> None:
    p = Path("/tmp") / f"fuzz-{abs(hash(text)) % 10**9}.bvh"
    p.write_text(head + text, errors="surrogateescape")
    try:
        read_bvh(p)
    except MotionFormatError:
        pass
    finally:
        p.unlink()


@settings(max_examples=max(200, N // 10), deadline=None)
@given(st.text(max_size=300))
def test_asf_and_amc_readers_raise_only_format_errors(text: str) -> None:
    p = Path("/tmp") / f"fuzz-{abs(hash(text)) % 10**9}"
    asf_p, amc_p = p.with_suffix(".asf"), p.with_suffix(".amc")
    asf_p.write_text(":bonedata\n" + text, errors="surrogateescape")
    amc_p.write_text("1\nroot " + text, errors="surrogateescape")
    try:
        try:
            asf = read_asf(asf_p)
        except MotionFormatError:
            asf = None
        if asf is not None:
            try:
                read_amc(amc_p, asf)
            except MotionFormatError:
                pass
    finally:
        asf_p.unlink()
        amc_p.unlink()


def test_encoder_output_always_parses() -> None:
    enc = StreamEncoder(CFG, session_id=9)
    keys = CFG.layout.keys_from_motion(builtin_motion("walk", 30.0, 2.0))
    n = 0
    for p in [p for k in keys for p in enc.push(k)] + enc.flush():
        pkt = Packet.parse(p)
        if pkt.kind == PacketType.DATA:
            h = pkt.header
            n += len(Fragments.parse(pkt.payload, h.count, CFG.fragment_layout, h.absent).key_ids)
    assert n == len(keys) * CFG.n_keys  # every key of every frame, once
