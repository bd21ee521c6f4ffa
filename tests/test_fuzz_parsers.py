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
from codec.fragment import TYPE_DATA, build_packet, parse_packet, split_fragments
from codec.stream import StreamConfig, StreamDecoder, StreamEncoder, preset
from sim.synth import builtin_skeleton
from transports import cobs
from transports.errors import MalformedFrame
from transports.serial import frame, unframe

CFG = preset("default", builtin_skeleton())
# scripts/fuzz.py raises this for its long hypothesis phase
N = int(os.environ.get("MOCAP_FUZZ_EXAMPLES", "300"))
SETTINGS = settings(
    max_examples=N, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@SETTINGS
@given(st.binary(max_size=300))
def test_packet_parser_accepts_only_valid_packets(data: bytes) -> None:
    try:
        pkt = parse_packet(data)
    except FragmentError:
        return
    # accepted: it must re-encode to the same bytes (CRC and header were right)
    assert (
        build_packet(
            pkt.kind, pkt.session, pkt.seq, pkt.generation, pkt.count, pkt.payload, pkt.absent
        )
        == data
    )


@SETTINGS
@given(
    st.integers(0, 0xFFFFFFFF), st.integers(0, 0xFFFF), st.integers(1, 40), st.binary(max_size=600)
)
def test_packet_round_trip_and_fragment_split(
    session: int, seq: int, count: int, payload: bytes
) -> None:
    pkt = parse_packet(build_packet(TYPE_DATA, session, seq, 0, count, payload))
    assert (pkt.session, pkt.seq, pkt.payload) == (session, seq, payload)
    try:
        frags = split_fragments(pkt, CFG.fragment_size)
    except FragmentError:
        assert len(payload) != count * CFG.fragment_size
        return
    assert b"".join(frags) == payload and len(frags) == count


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
        assert dec.push(d, i / 30.0) is False or parse_packet(d).session == 1
    assert np.isfinite(np.array([f.positions for f in dec.flush(5)])).all()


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
    keys = CFG.layout.keys_from_motion(
        __import__("sim.synth", fromlist=["x"]).builtin_motion("walk", 30.0, 2.0)
    )
    for k in keys:
        for p in enc.push(k):
            split_fragments(parse_packet(p), CFG.fragment_size)
