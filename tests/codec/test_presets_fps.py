"""Presets at other frame rates: the latency classes and their baselines keep their window
and offsets in time (``codec.stream.config.preset_at``); the paper's presets keep frames."""

from __future__ import annotations

import pytest

from codec.stream import PRESETS, preset
from codec.stream.config import NUDGE_MAX, REFERENCE_FPS, TIMED_PRESETS, preset_at
from codec.stream.schema import MAX_WINDOW
from node.sources import load_motion

SK = load_motion("builtin:flip", fps=30).skeleton
# the classes' budgets of added delay (issue 12): broadcast, interactive, live
BUDGET_S = {"default": 10.0, "interactive": 1.0, "live": 0.150}


def _class(name: str) -> str:
    return name.split("-")[0] if name != "equal-delay" else "default"


@pytest.mark.parametrize("fps", [24.0, 25.0, 60.0, 120.0])
@pytest.mark.parametrize("name", sorted(TIMED_PRESETS))
def test_a_timed_preset_keeps_its_times(name: str, fps: float) -> None:
    ref = preset(name, SK)
    cfg = preset(name, SK, fps=fps)
    assert cfg.fps == fps
    # never more delay than at the reference rate, and at most the frames that do not scale
    # (Schedule.latency_frames' constant: 2 D_I + D_L - 1) and the rounding less
    baseline = name != _class(name) and name != "equal-delay"
    if fps > REFERENCE_FPS:  # (below it live's three offsets take 4 frames)
        # a baseline may take its class preset's delay at 30 fps (fec: one frame more)
        most = max(ref.latency_s, preset(_class(name), SK).latency_s) if baseline else ref.latency_s
        assert cfg.latency_s <= most + 1e-9
    assert cfg.latency_s >= ref.latency_s - 2.0 / REFERENCE_FPS - 3.0 / fps
    # rounded, shortened by up to half a reference frame for the delay, and moved by up to
    # NUDGE_MAX frames (the window by half that) off schedules with frames on one residue
    # (tests/codec/test_presets.py)
    nudge = NUDGE_MAX if fps != REFERENCE_FPS else 0
    if ref.window > 1:
        most_w = (1.5 + nudge // 2) / fps + 0.5 / REFERENCE_FPS
        assert abs(cfg.window / fps - ref.window / REFERENCE_FPS) <= most_w
    for d, d_ref in zip(cfg.offsets, ref.offsets, strict=True):
        assert abs(d / fps - d_ref / REFERENCE_FPS) <= (1.0 + nudge) / fps + 1.0 / REFERENCE_FPS
    assert list(cfg.offsets) == sorted(set(cfg.offsets), key=abs)  # distinct, rising in size
    if fps > REFERENCE_FPS:  # (at 24 fps one frame is already 42 ms of live's 150)
        assert cfg.latency_s <= BUDGET_S[_class(name)] + 1e-9
    if baseline:  # at least its class preset's delay, or a frame short (a fec window's step)
        of = preset(_class(name), SK, fps=fps).latency_s
        assert cfg.latency_s >= of - 1.0 / fps - 1e-9


def test_at_the_reference_rate_a_preset_is_its_table() -> None:
    for name in PRESETS:
        cfg = preset(name, SK, fps=REFERENCE_FPS)
        fields = preset_at(name, REFERENCE_FPS)
        assert (cfg.window, cfg.offsets) == (fields["window"], tuple(fields.get("offsets", ())))
        assert cfg.to_bytes() == preset(name, SK).to_bytes()


@pytest.mark.parametrize("name", sorted(set(PRESETS) - TIMED_PRESETS))
def test_the_paper_s_presets_keep_their_frames(name: str) -> None:
    ref, cfg = preset(name, SK), preset(name, SK, fps=120.0)
    assert (cfg.window, cfg.offsets) == (ref.window, ref.offsets)


def test_the_window_stops_at_the_most_a_receiver_takes() -> None:
    cfg = preset("default-fec", SK, fps=240.0)  # 150 frames at 30 fps would be 1200
    assert cfg.window == MAX_WINDOW
    assert cfg.latency_s <= BUDGET_S["default"]


def test_a_trailing_schedule_stops_at_the_most_a_receiver_takes() -> None:
    """`default` at 240 fps: its offsets, -640, -1040, -1448 by time alone, stop at
    MAX_TRAIL, and its delay at MAX_LATENCY_FRAMES (7.5 s of its 10); the first moves a
    frame off a residue (tests/codec/test_presets.py)."""
    from codec.stream.schema import MAX_LATENCY_FRAMES, MAX_TRAIL

    cfg = preset("default", SK, fps=240.0)
    assert cfg.offsets == (-639, -1040, -MAX_TRAIL)
    assert cfg.latency_frames <= MAX_LATENCY_FRAMES
    assert cfg.latency_s <= BUDGET_S["default"]


def test_explicit_fields_win_over_the_scaling() -> None:
    cfg = preset("default", SK, fps=120.0, window=140, offsets=(12, 16, 21))
    assert (cfg.window, cfg.offsets) == (140, (12, 16, 21))
    assert preset("live", SK, fps=120.0).offsets == (3, 8, 12)  # (4, 8, 12: all even)


def test_few_frames_a_second_drop_the_interleaver_before_the_offsets_collide() -> None:
    for fps in (4.5, 5.0, 6.0, 6.8):  # interactive's 3 frames would be 0 or 1, for 3 offsets
        cfg = preset("interactive", SK, fps=fps)
        assert cfg.window == 1 and len(set(cfg.offsets)) == 3 and max(cfg.offsets) < 0
        assert cfg.latency_s <= BUDGET_S["interactive"]


def test_a_fec_block_scaled_past_its_shares_is_shortened() -> None:
    from codec.stream.fec import MAX_BLOCK_SHARES

    ref = preset("default-fec", SK, max_packet_size=128)  # many packets a frame
    cfg = preset("default-fec", SK, fps=120.0, max_packet_size=128)
    lay = cfg.fec_layout
    assert lay.n_data + lay.n_parity <= MAX_BLOCK_SHARES
    assert ref.window < cfg.window < 4 * ref.window


def test_any_real_rate_scales() -> None:
    import numpy as np

    want = preset("default", SK, fps=120.0).window
    for fps in (120, np.float32(120.0), np.int64(120), np.float64(120.0)):
        assert preset("default", SK, fps=fps).window == want


def test_the_decoder_looks_as_far_in_time_within_the_ring_it_had() -> None:
    from codec.stream import StreamDecoder
    from codec.stream.decoder import RING_MOST, WINDOW_BACK

    ref = StreamDecoder(preset("default", SK))
    fast = StreamDecoder(preset("default", SK, fps=120.0))
    assert ref.back == WINDOW_BACK and fast.back == 4 * WINDOW_BACK  # 3.2 s both
    assert fast.ahead == fast.config.latency_frames + 2  # its whole delay, as at 30 fps
    # the costliest schedule a peer can send, at the highest rate: no bigger ring than before
    worst = preset("default", SK, fps=240.0, window=MAX_WINDOW, offsets=(200, 400, 600))
    dec = StreamDecoder(worst)
    assert dec.ring <= RING_MOST and dec.back >= WINDOW_BACK
