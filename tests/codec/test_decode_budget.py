"""The per-frame decode budget (codec.stream.decoder.recover_budget) spent by what keys cost.

A 100-key rig at 120 fps gets a budget of fewer worst-case keys than a frame holds. A key its
syndromes pin down is a table lookup, charged pinned_key_cost of an ML key; an ML search is
charged what it scored (the kernel skips a key the rest cannot pay for at its worst:
tests/codec/test_ml.py); no frame spends more than its budget.
"""

from __future__ import annotations

import pytest

from codec.skeleton import resample
from codec.stream import StreamDecoder, decoder, preset, syndromes
from node.bench_decode import bench_motion, grow_rig, time_worst_frames, worst_every, worst_pattern
from sim.synth import builtin_motion


@pytest.fixture(scope="module")
def rig_120() -> object:
    return grow_rig(resample(builtin_motion("flip", seconds=6.0), 120.0), 100)


def _spend_checked(monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, float]]:
    """Record (budget, spent) of every call of the decoder's frame recovery."""
    calls: list[tuple[float, float]] = []
    real = StreamDecoder._recover

    def recover(self: StreamDecoder, *a: object, **k: object) -> float:
        spent = real(self, *a, **k)  # type: ignore[arg-type]
        budget = a[5] if len(a) > 5 else k["budget"]
        calls.append((float(budget), spent))  # type: ignore[arg-type]
        return spent

    monkeypatch.setattr(StreamDecoder, "_recover", recover)
    return calls


def test_keys_their_syndromes_pin_down_are_not_cut_short_by_the_budget(
    rig_120: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`live` sends a frame's syndromes before its keys, so a frame whose own packets were
    lost is found out at its deadline, with every syndrome in: each key is then exact for a
    table lookup. The whole 100-key frame comes back, though the budget is 53 worst-case ML
    keys."""
    cfg = preset("live", rig_120.skeleton, fps=120.0)  # type: ignore[attr-defined]
    assert cfg.offsets == (3, 8, 12) and cfg.n_keys == 100  # (4, 8, 12 off one residue)
    budget = decoder.recover_budget(cfg)
    assert budget < cfg.n_keys
    assert 0 < decoder.pinned_key_cost(cfg) < 0.2
    calls = _spend_checked(monkeypatch)
    # every 5th frame loses its own packets; no offset is a multiple of 5, so every
    # syndrome of a lost frame arrives
    res = time_worst_frames(rig_120, cfg, every=5)  # type: ignore[arg-type]
    assert res["frames_timed"] > 0 and res["all_keys_lost"]
    assert res["recovered_share"] == 1.0
    assert calls and all(spent <= b + 1e-9 for b, spent in calls)


LEADING = {"window": 44, "offsets": (8, 20, 32)}


def test_ml_searches_are_charged_what_they_score_within_the_budget(
    rig_120: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With one syndrome left per lost key (bench decode's worst frame: `interactive` at 120
    fps, offsets 8, 20, 32, every 8th frame lost with its carriers at 8 and 32), each key is
    an ML search. Priced at its worst, recover_budget of them would fit; charged what they
    score (a good estimate: a few candidates each), the whole frame does, and no frame
    spends more than its budget. (The early pass is off, so every decode is a deadline
    pass's.)"""
    monkeypatch.setattr(decoder, "EARLY_ML", False)
    # (the leading schedule `interactive` had before its offsets trailed: bench decode's
    # worst frame is built for it)
    cfg = preset("interactive", rig_120.skeleton, fps=120.0, **LEADING)  # type: ignore[attr-defined]
    assert cfg.offsets == (8, 20, 32) and worst_every(cfg.offsets) == 8
    budget = decoder.recover_budget(cfg)
    assert budget < cfg.n_keys
    calls = _spend_checked(monkeypatch)
    res = time_worst_frames(rig_120, cfg)  # type: ignore[arg-type]
    assert res["frames_timed"] > 0 and res["all_keys_lost"]
    assert res["recovered_share"] > budget / cfg.n_keys
    assert calls and all(spent <= b + 1e-9 for b, spent in calls)
    assert max(spent for _, spent in calls) > 0.2 * budget  # (the heavy frames are timed)


def test_a_code_whose_slices_cannot_pin_a_key_is_searched_within_the_budget(
    rig_120: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`live` with one 32-bit offset for its 48-bit keys (a config a peer may send): every
    syndrome in still leaves 16 bits free, so no key is priced as pinned. A fully lost frame
    searches its keys, with their LLRs, each charged as a search, and gets them back."""
    cfg = preset("live", rig_120.skeleton, fps=120.0, offsets=(1,))  # type: ignore[attr-defined]
    assert not cfg.mother.pins
    budget = decoder.recover_budget(cfg)
    calls = _spend_checked(monkeypatch)
    res = time_worst_frames(rig_120, cfg, every=5)  # type: ignore[arg-type]
    assert res["frames_timed"] > 0 and res["all_keys_lost"]
    assert res["recovered_share"] > 0.5 * budget / cfg.n_keys
    assert calls and all(spent <= b + 1e-9 for b, spent in calls)
    # each key charged at least a search's least cost (not a pinned key's)
    least = (decoder._llr_us(cfg) + syndromes.KEY_US_BASE) / decoder._key_us(cfg)
    assert max(spent for _, spent in calls) >= least * 0.5 * budget


def test_a_config_whose_keys_are_never_pinned_keeps_the_key_count_budget(
    rig_120: object,
) -> None:
    """`paper` (one ldpc syndrome, no rate-compatible slices) has no pinned keys and no ML
    search: a frame decodes at most recover_budget keys, as before."""
    cfg = preset("paper", rig_120.skeleton, fps=120.0)  # type: ignore[attr-defined]
    budget = decoder.recover_budget(cfg)
    assert budget < cfg.n_keys
    res = time_worst_frames(rig_120, cfg)  # type: ignore[arg-type]
    assert res["frames_timed"] > 0 and res["all_keys_lost"]
    assert 0 < res["recovered_share"] <= budget / cfg.n_keys + 1e-9


def test_a_frame_of_worst_case_searches_spends_its_budget_and_no_more(
    rig_120: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every estimate's sigma widened until each search runs to its worst (65 candidates
    scored at 120 fps): the kernel skips the keys the budget cannot pay for, each frame
    spends at most its budget and, in the heaviest ones, all but one key's worth of it.
    Paid its LLRs first, such a frame searches 45-51 of a 100-key frame's lost keys (45
    if every search runs to its worst; 53 worst-case keys of budget; the ninth session's
    count gave 39)."""
    from codec.curves import RingCurves

    real_estimate = RingCurves.estimate

    def wide(self: RingCurves, *a: object, **k: object) -> tuple[object, object, object]:
        est, sigma, held = real_estimate(self, *a, **k)  # type: ignore[arg-type]
        return est, sigma * 300.0, held

    monkeypatch.setattr(RingCurves, "estimate", wide)
    monkeypatch.setattr(decoder, "EARLY_ML", False)
    tries: list[tuple[int, int]] = []
    real_decode = syndromes.SyndromeDecoder.decode

    def decode(self: syndromes.SyndromeDecoder, *a: object, **k: object) -> object:
        res = real_decode(self, *a, **k)  # type: ignore[arg-type]
        tries.append((len(a[0]), res.skipped))  # type: ignore[arg-type]
        return res

    monkeypatch.setattr(syndromes.SyndromeDecoder, "decode", decode)
    # (the leading schedule `interactive` had before its offsets trailed: bench decode's
    # worst frame is built for it)
    cfg = preset("interactive", rig_120.skeleton, fps=120.0, **LEADING)  # type: ignore[attr-defined]
    budget = decoder.recover_budget(cfg)
    calls = _spend_checked(monkeypatch)
    res = time_worst_frames(rig_120, cfg)  # type: ignore[arg-type]
    assert res["frames_timed"] > 0 and res["all_keys_lost"]
    assert calls and all(spent <= b + 1e-9 for b, spent in calls)
    worst_key = 1.0  # (the budget's unit: one worst-case search)
    assert max(spent for _, spent in calls) > budget - worst_key
    heavy = [(n, skipped) for n, skipped in tries if skipped]
    assert heavy and all(40 <= n - skipped < budget for n, skipped in heavy)


@pytest.mark.parametrize("fps", [30.0, 120.0])
@pytest.mark.parametrize("name", ["default", "interactive", "live", "paper", "radio"])
def test_bench_decodes_worst_frame_leaves_each_lost_key_one_slice(
    name: str, fps: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """bench decode's worst frame (worst_pattern) for every schedule the presets use,
    trailing offsets among them (-8, -16, -24: no period that divides two of them spares the
    third): the target frames lose all their own packets and every key is left the
    redundancy of exactly one offset, so it times ML searches, not keys pinned down by two
    slices. (A copy is taken on arrival: the copies' worst frame has nothing to decode.)"""
    motion, _ = bench_motion(None, fps, 25.0)  # (default: 11 s to warm up, 10 s of delay)
    cfg = preset(name, motion.skeleton, fps=fps)
    pat = worst_pattern(cfg.offsets)
    warm = 2 * cfg.window + cfg.lead + cfg.trail + 30
    seen: list[int] = []
    real = StreamDecoder._recover

    def recover(
        self: StreamDecoder, t: int, slot: int, lost: object, *a: object, **k: object
    ) -> float:
        if pat.target(t, warm):
            red = self._red_have[slot][:, lost]
            seen.extend(red.sum(axis=0).tolist())
        return real(self, t, slot, lost, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(StreamDecoder, "_recover", recover)
    monkeypatch.setattr(decoder, "EARLY_ML", False)  # (every decode at its deadline)
    res = time_worst_frames(motion, cfg)
    assert res["frames_timed"] > 0 and res["all_keys_lost"]
    assert res["pattern"] == {"every": pat.every, "dropped_offsets": list(pat.dropped)}
    assert seen and set(seen) == {1}, sorted(set(seen))
