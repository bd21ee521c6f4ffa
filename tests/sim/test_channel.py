from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from sim.channel import (
    MAX_TRACE_BYTES,
    Bernoulli,
    ChannelSpecError,
    GilbertElliott,
    GilbertElliottTime,
    Impairments,
    LinkModel,
    TraceReplay,
    loss_stats,
    parse_loss,
)


def test_loss_stats_counts_runs() -> None:
    s = loss_stats(np.array([1, 1, 0, 0, 1, 0, 1, 1, 1], dtype=bool))
    assert (s.lost, s.bursts, s.mean_burst) == (6, 3, 2.0)
    assert loss_stats(np.zeros(0, dtype=bool)).loss_rate == 0.0


def test_gilbert_elliott_from_loss_and_burst() -> None:
    ge = GilbertElliott.from_loss_burst(0.74, 35, seed=1)
    assert ge.r == pytest.approx(1 / 35)
    assert ge.expected_loss == pytest.approx(0.74)
    s = loss_stats(ge.pattern(300_000))
    assert s.loss_rate == pytest.approx(0.74, abs=0.02)
    assert s.mean_burst == pytest.approx(35, rel=0.03)


def test_netem_style_parameters() -> None:
    ge = parse_loss("ge:0.05,0.5,0.8,0.01", seed=2)
    assert isinstance(ge, GilbertElliott)
    want = 0.05 / 0.55 * 0.8 + 0.5 / 0.55 * 0.01
    assert ge.expected_loss == pytest.approx(want)
    assert loss_stats(ge.pattern(200_000)).loss_rate == pytest.approx(want, abs=0.01)


def test_seeded_models_repeat() -> None:
    a = parse_loss("ge:0.3,5", seed=4).pattern(1000)
    b = parse_loss("ge:0.3,5", seed=4).pattern(1000)
    c = parse_loss("ge:0.3,5", seed=5).pattern(1000)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert isinstance(parse_loss("bernoulli:0.2"), Bernoulli)
    assert not parse_loss("none").pattern(10).any()


def test_trace_replay(tmp_path: Path) -> None:
    f = tmp_path / "t.txt"
    f.write_text("# lost packets\n0 1 1\n0\n")
    t = parse_loss(f"trace:{f}")
    assert isinstance(t, TraceReplay)
    assert t.pattern(8).tolist() == [False, True, True, False, False, True, True, False]
    f.write_text("0 1 x\n")
    with pytest.raises(ChannelSpecError, match=r"t.txt:1: expected 0 or 1"):
        parse_loss(f"trace:{f}")


@pytest.mark.parametrize(
    "spec",
    [
        "ge:1.7,3",
        "bernoulli:-0.1",
        "ge:0.9,1",
        "ge:0.5",
        "x:1",
        "bernoulli:abc",
        "trace:/nonexistent/file",
    ],
)
def test_bad_specs(spec: str) -> None:
    with pytest.raises(ChannelSpecError):
        parse_loss(spec)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("gauss:3", "bad loss spec 'gauss:3': unknown model 'gauss'; expected none, bernoulli:P"),
        ("x:abc", "unknown model 'x'"),
        ("ge:p=0.1,r=0.5", "loss spec 'ge:p=0.1,r=0.5': expected numbers after 'ge:'"),
        ("bernoulli:0.1,0.2", "bad loss spec 'bernoulli:0.1,0.2': expected none, bernoulli:P"),
        ("none:3", "bad loss spec 'none:3'"),
    ],
)
def test_bad_specs_say_what_is_wrong_in_one_line(spec: str, message: str) -> None:
    with pytest.raises(ChannelSpecError) as e:
        parse_loss(spec)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_translated_errors_keep_their_cause(tmp_path: Path) -> None:
    with pytest.raises(ChannelSpecError, match="cannot read loss trace") as e:
        parse_loss(f"trace:{tmp_path / 'missing.txt'}")
    assert isinstance(e.value.__cause__, FileNotFoundError)
    with pytest.raises(ChannelSpecError, match="expected numbers") as e:
        parse_loss("bernoulli:abc")
    assert isinstance(e.value.__cause__, ValueError)


def test_link_model_impairments_are_seeded() -> None:
    def run() -> list[tuple[float, bytes]]:
        link = LinkModel(
            parse_loss("bernoulli:0.2", 1),
            Impairments(delay_ms=10, jitter_ms=5, duplicate=0.1, corrupt=0.1),
            3,
        )
        out = []
        for i in range(500):
            out += link.apply(bytes([i % 256]) * 4, i * 0.01)
        return out

    a, b = run(), run()
    assert a == b
    # every copy arrives 10-15 ms (delay plus jitter) after its packet went out: packet i,
    # whose bytes say i mod 256 (a corruption changes one of four), was sent at i * 10 ms
    i, sent_at = 0, []
    for _, data in a:
        i += (max(set(data), key=data.count) - i) % 256  # a duplicate keeps i
        sent_at.append(i * 0.01)
    late = np.array([t for t, _ in a]) - np.array(sent_at)
    assert late.min() >= 0.010 - 1e-9 and late.max() <= 0.015 + 1e-9, (late.min(), late.max())
    assert len(set(sent_at)) < len(a) and any(len(set(d)) > 1 for _, d in a)  # dup, corrupt
    with pytest.raises(ChannelSpecError):
        Impairments(duplicate=2.0)


def test_trace_files_are_bounded_regular_files(tmp_path: Path) -> None:
    """A device or FIFO is refused before any read (``/dev/zero`` was read without bound, a
    FIFO blocked in open); a trace of exactly MAX_TRACE_BYTES still loads."""
    with pytest.raises(ChannelSpecError, match="/dev/zero: not a regular file"):
        parse_loss("trace:/dev/zero")
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(ChannelSpecError, match="not a regular file"):
        parse_loss(f"trace:{fifo}")
    full = tmp_path / "full.txt"
    full.write_bytes(b"01" * (MAX_TRACE_BYTES // 2))
    assert parse_loss(f"trace:{full}").expected_loss == 0.5
    with full.open("ab") as f:
        f.write(b"1")
    with pytest.raises(ChannelSpecError, match="larger than"):
        parse_loss(f"trace:{full}")


# -- ge-ms: Gilbert-Elliott in time ---------------------------------------------------------
def test_ge_ms_loss_and_burst_in_milliseconds() -> None:
    """Sampled densely (1 kHz), the loss is LOSS and a Bad period lasts BURST_MS."""
    ge = parse_loss("ge-ms:0.3,100", seed=1)
    assert isinstance(ge, GilbertElliottTime) and ge.expected_loss == 0.3
    t = np.arange(600_000) / 1000.0
    s = loss_stats(ge.pattern_at(t))
    assert s.loss_rate == pytest.approx(0.3, abs=0.02)
    assert s.mean_burst == pytest.approx(100, rel=0.06)  # packets 1 ms apart


def test_ge_ms_is_the_same_channel_whatever_the_packet_rate() -> None:
    """At 30 and at 300 packets/s the same share of time is lost, and a burst costs the
    faster stream ten times the packets (the point of giving bursts in ms)."""
    slow = loss_stats(parse_loss("ge-ms:0.5,200", seed=2).pattern_at(np.arange(60_000) / 30))
    fast = loss_stats(parse_loss("ge-ms:0.5,200", seed=3).pattern_at(np.arange(600_000) / 300))
    assert slow.loss_rate == pytest.approx(0.5, abs=0.03)
    assert fast.loss_rate == pytest.approx(0.5, abs=0.03)
    # a run of losses sampled every dt lasts about burst / dt + 1 packets
    assert fast.mean_burst / slow.mean_burst == pytest.approx(61 / 7, rel=0.15)


def test_ge_ms_packets_at_one_instant_share_the_state() -> None:
    ge = parse_loss("ge-ms:0.4,50", seed=4)
    t = np.repeat(np.arange(2000) / 30, 6)  # six packets a frame, sent back to back
    lost = ge.pattern_at(t).reshape(-1, 6)
    assert (lost.all(axis=1) | ~lost.any(axis=1)).all() and lost.any()
    # reordered (earlier) times do not go back in time: they share the last state
    ge2 = parse_loss("ge-ms:0.4,50", seed=4)
    first = ge2.lost_at(10.0)
    assert all(ge2.lost_at(9.0) == first for _ in range(20))


def test_ge_ms_is_seeded_and_needs_times() -> None:
    t = np.arange(500) / 30
    a = parse_loss("ge-ms:0.3,100", seed=5).pattern_at(t)
    b = parse_loss("ge-ms:0.3,100", seed=5).pattern_at(t)
    c = parse_loss("ge-ms:0.3,100", seed=6).pattern_at(t)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(ChannelSpecError, match="ge-ms loss needs each packet's send time"):
        parse_loss("ge-ms:0.3,100").lost()
    # the packet-counted models ignore the time they are given
    ge, ge_t = parse_loss("ge:0.3,5", seed=7), parse_loss("ge:0.3,5", seed=7)
    assert [ge.lost() for _ in range(300)] == [ge_t.lost_at(99.0) for _ in range(300)]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("ge-ms:1.0,10", r"loss must be in \[0, 1\)"),
        ("ge-ms:nan,10", r"loss must be in \[0, 1\)"),
        ("ge-ms:0.3,0", r"mean burst must be in \[1, 60000\] ms"),
        ("ge-ms:0.3,0.5", r"mean burst must be in \[1, 60000\] ms"),
        ("ge-ms:0.3,1e9", r"mean burst must be in"),
        ("ge-ms:0.3,inf", r"mean burst must be in"),
        ("ge-ms:0.3", r"expected none, bernoulli:P, .* ge-ms:LOSS,BURST_MS"),
        ("ge-ms:a,b", r"expected numbers after 'ge-ms:'"),
    ],
)
def test_ge_ms_bad_specs(spec: str, message: str) -> None:
    with pytest.raises(ChannelSpecError, match=message):
        parse_loss(spec)


def test_link_model_loses_by_send_time() -> None:
    """The relay's and the virtual link's model: packets of one instant share a fate."""
    link = LinkModel(parse_loss("ge-ms:0.5,100", seed=8))
    fates = [[bool(link.apply(b"x", t / 30)) for _ in range(4)] for t in range(900)]
    assert all(len(set(f)) == 1 for f in fates)
    assert 0.35 < link.dropped / (link.dropped + link.passed) < 0.65


def test_ge_ms_streams_of_any_packet_count_meet_the_same_channel() -> None:
    """One seed, one path in time: a stream of one packet a tick, one of five, and one that
    starts three ticks later and skips ticks lose the same ticks (the fifteenth session's
    review: each packet drew its own transition, so presets of different packet counts were
    not paired)."""
    ticks = np.arange(3000) / 30
    one = parse_loss("ge-ms:0.3,100", seed=8).pattern_at(ticks)
    five = parse_loss("ge-ms:0.3,100", seed=8).pattern_at(np.repeat(ticks, 5)).reshape(-1, 5)
    assert (five == one[:, None]).all() and 0.2 < one.mean() < 0.4
    late = parse_loss("ge-ms:0.3,100", seed=8).pattern_at(ticks[3::2])
    assert np.array_equal(late, one[3::2])
    # a clock far from 0 (a link's) starts the path at its first packet
    far = parse_loss("ge-ms:0.3,100", seed=8).pattern_at(1e6 + ticks)
    assert far.dtype == bool and len(far) == len(ticks)


def test_ge_ms_costs_little_whatever_the_clock() -> None:
    """A first packet an hour from 0 (a relay on a machine up that long), a silence of ten
    minutes at the shortest burst, and a non-finite time: bounded work, or refused (the
    review drew every period: 10 s for a first packet at 3,000 s in 0.1-ms bursts)."""
    ge = parse_loss("ge-ms:0.5,1", seed=9)
    assert isinstance(ge, GilbertElliottTime)
    periods: list[float] = []
    draw = ge._sojourn

    def counted() -> float:
        periods.append(draw())
        return periods[-1]

    ge._sojourn = counted  # type: ignore[method-assign]
    ge.lost_at(3000.0)
    ge.lost_at(3600.0)  # ten minutes on: 300,000 periods of 2 ms, none of them drawn
    assert len(periods) < 10
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ChannelSpecError, match="must be finite"):
            ge.lost_at(bad)
