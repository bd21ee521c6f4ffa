"""The rc decoder's joint step: a frame's keys that lone syndrome slices left ambiguous,
decoded together over the skeleton's rigid bones (codec.stream._joint_kernels,
SyndromeDecoder._decode_joint)."""

from __future__ import annotations

import numpy as np
import pytest

from codec.stream import JointStatus, preset, syndromes
from codec.stream._joint_kernels import _joint_tree
from sim.synth import builtin_motion
from tests import naive


def _forest(rng: np.random.Generator, n: int) -> np.ndarray:
    parent = np.full(n, -1, dtype=np.int64)
    for i in range(1, n):
        if rng.random() < 0.8:
            parent[i] = rng.integers(0, i)
    return parent


@pytest.mark.kernels
@pytest.mark.parametrize("seed", range(12))
def test_joint_tree_equals_enumerating_every_assignment(seed: int) -> None:
    """Marginals on random forests of up to 5 keys with up to 3 candidates each (some near
    a bone's length from a neighbour's, some not), the other state present or not."""
    rng = np.random.default_rng(seed)
    n, t = int(rng.integers(1, 6)), 3
    parent = _forest(rng, n)
    length = rng.uniform(0.1, 0.4, n)
    cand = np.zeros((n, t, 3))
    for i in range(n):
        base = rng.normal(0, 0.3, 3) if parent[i] < 0 else cand[parent[i], 0]
        for a in range(t):
            d = rng.normal(0, 1, 3)
            r = length[i] + (rng.normal(0, 0.003) if a == 0 else rng.uniform(-0.2, 0.2))
            cand[i, a] = base + r * d / np.linalg.norm(d)
    cnt = rng.integers(0, t + 1, n).astype(np.int64)
    unary = np.full((n, t + 1), -np.inf)
    for i in range(n):
        unary[i, : cnt[i]] = rng.normal(0, 2, cnt[i])
        if rng.random() < 0.7 or cnt[i] == 0:  # (a key without candidates: other only)
            unary[i, t] = rng.normal(-2, 1)
    depth = np.array([0 if parent[i] < 0 else 1 + i for i in range(n)])  # (parents first)
    order = np.argsort(depth, kind="stable").astype(np.int64)
    best = np.empty(n, dtype=np.int64)
    post = np.empty(n)
    _joint_tree(cand, unary, cnt, parent, length, order, 0.002, 4.0, -8.0, best, post)
    want_best, want_post = naive.joint_bones(cand, unary, cnt, parent, length, 0.002, 4.0, -8.0)
    np.testing.assert_allclose(post, want_post, rtol=1e-9, atol=1e-12)
    clear = want_post > 0.5 + 1e-9  # (ties may break either way)
    assert (best[clear] == want_best[clear]).all()


def _lone_slice_frames(
    joint_top: int, monkeypatch: pytest.MonkeyPatch, off: float = 0.4, sd: float = 0.3
) -> tuple[int, int, int]:
    """Every key of a frame lost with one 32-bit slice and an estimate ``off`` metres off
    (an outage of many frames: the body moved on), sigma ``sd``, no key of the frame known:
    (keys, recovered, wrong) over the frames of a walk."""
    monkeypatch.setattr(syndromes, "JOINT_TOP", joint_top)
    motion = builtin_motion("walk")
    cfg = preset("interactive", motion.skeleton)
    dec = syndromes.SyndromeDecoder(cfg)
    q = cfg.quantizer
    frames = cfg.layout.keys_from_motion(motion)
    rng = np.random.default_rng(7)
    n = got = wrong = 0
    lost = np.arange(cfg.n_keys, dtype=np.int64)
    for f in range(0, frames.shape[0], 5):
        keys = q.round_trip(frames[f])
        red = cfg.mother.packed_syndromes(q.to_bits(keys)).transpose(1, 0, 2)
        have = np.zeros((len(cfg.offsets), cfg.n_keys), dtype=bool)
        have[f % len(cfg.offsets)] = True
        shift = rng.normal(0, 1, 3)
        est = keys + off * shift / np.linalg.norm(shift) + rng.normal(0, 0.05, keys.shape)
        sigma = np.full(keys.shape, sd)
        res = dec.decode(lost, red, have, est, sigma)
        n += cfg.n_keys
        got += int(res.ok.sum())
        wrong += int((res.ok & ~(res.values == keys).all(axis=1)).sum())
    return n, got, wrong


def test_a_frame_of_lone_slices_with_a_poor_estimate_comes_back_over_its_bones(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Alone, each key's search finds its coset crowded within the estimate's spread and
    gives up; decoded together, the candidates a bone's length apart are the true keys."""
    top = syndromes.JOINT_TOP
    n, alone, wrong_alone = _lone_slice_frames(0, monkeypatch)
    _, joint, wrong = _lone_slice_frames(top, monkeypatch)
    assert alone < 0.5 * n
    assert joint > alone + 0.3 * n, (n, alone, joint)
    assert wrong <= 0.005 * joint + 1 and wrong_alone <= 0.005 * alone + 1


def test_keys_the_bone_check_took_back_go_to_the_joint_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With a confident estimate 0.4 m off (sigma 0.1 m) the search takes a wrong coset
    member for some keys, and the bone check un-recovers them; they go on to the joint
    step with the rest (JOINT_AFTER_BONES) instead of staying lost: measured 4165 -> 5204
    of 6240 keys, 78 -> 65 wrong. On the tuning clips (6 seeds) it took `default`'s
    trailing -80, -120, -161 from 4.58 to 4.00 mm at 74 %/35."""
    top = syndromes.JOINT_TOP
    monkeypatch.setattr(syndromes, "JOINT_AFTER_BONES", False)
    n, before, wrong_before = _lone_slice_frames(top, monkeypatch, 0.4, 0.1)
    monkeypatch.setattr(syndromes, "JOINT_AFTER_BONES", True)
    _, after, wrong = _lone_slice_frames(top, monkeypatch, 0.4, 0.1)
    assert after > before + 0.1 * n, (n, before, after)
    assert wrong <= wrong_before


def _wrong_at_loop_seams(min_share: float, monkeypatch: pytest.MonkeyPatch) -> tuple[int, int]:
    """A 4-s walk sent looped (``send --loop``: its root jumps 3.7 m back at every seam) on
    `interactive` at 30 %/5: (keys recovered, keys recovered wrong) over a few seeds."""
    from codec.skeleton import Motion
    from sim.channel import parse_loss
    from sim.experiment import simulate_stream

    monkeypatch.setattr(syndromes, "JOINT_MIN_SHARE", min_share)
    walk = builtin_motion("walk", 30.0, 4.0)
    idx = np.arange(600) % walk.n_frames
    m = Motion(walk.skeleton, 30.0, walk.rotations[idx], walk.translations[idx], None, "loop")
    cfg = preset("interactive", m.skeleton)
    truth = cfg.quantizer.round_trip(cfg.layout.keys_from_motion(m))
    rec = wrong = 0
    for seed in (1, 2, 3):
        run = simulate_stream(m, cfg, parse_loss("ge:0.3,5", seed))
        got = run.key_status == JointStatus.RECOVERED
        exact = (run.keys == truth[run.frame_index]).all(axis=-1)
        rec += int(got.sum())
        wrong += int((got & ~exact).sum())
    return rec, wrong


def test_a_loop_seam_does_not_make_chains_of_wrong_keys(monkeypatch: pytest.MonkeyPatch) -> None:
    """At a loop's seam every estimate bridges a jump of metres with a sigma of decimetres,
    so no candidate near it is the truth, yet some of them sit a bone's length apart by
    chance: a joint decode that takes only such a chain (under JOINT_MIN_SHARE of its keys)
    is refused. Accepting any chain made keys metres off at the seams."""
    rec, wrong = _wrong_at_loop_seams(syndromes.JOINT_MIN_SHARE, monkeypatch)
    _, wrong_any = _wrong_at_loop_seams(0.0, monkeypatch)
    assert wrong_any > wrong
    assert wrong <= 0.005 * rec


def test_a_key_is_taken_only_where_a_bone_holds_it_to_a_taken_or_known_neighbour() -> None:
    """A child whose parent went to the other state (its truth outside its box) has only
    its own estimate for it, which its search had found too poor: it is not taken (the
    review found such keys decoded 1.7 m off their bones). Two keys a bone apart hold each
    other; a key a known anchor holds stays taken alone."""
    motion = builtin_motion("walk")
    dec = syndromes.SyndromeDecoder(preset("interactive", motion.skeleton))
    vals = np.array([[0.0, 0.0, 0.0], [0.0, 0.3, 0.0], [1.0, 1.0, 1.0]])
    par = np.array([-1, 0, 1])
    bone = np.array([0.0, 0.3, 0.5])
    anc, alen, cnt = np.zeros((3, 2, 3)), np.zeros((3, 2)), np.zeros(3, dtype=np.int64)
    took = np.array([False, True, True])  # the parent not taken; key 2 1.5 m off its bone
    assert not dec._supported(took, vals, par, bone, anc, alen, cnt).any()
    took = np.array([True, True, True])  # 0 and 1 hold each other; 2 is off its bone
    got = dec._supported(took, vals, par, bone, anc, alen, cnt)
    assert got.tolist() == [True, True, False]
    anc[2, 0], alen[2, 0], cnt[2] = [1.0, 1.2, 1.0], 0.2, 1  # a known joint 0.2 m from it
    got = dec._supported(took, vals, par, bone, anc, alen, cnt)
    assert got.tolist() == [True, True, True]


def test_the_joint_step_spends_within_its_own_budget_and_shares_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Over a stream at heavy loss, the joint step's cost in the time model stays within
    JOINT_SHARE of each frame period (early and playout passes together), and a receiver
    with two live performers gives each half of it."""
    from codec.stream import StreamEncoder, StreamReceiver, decoder
    from sim.channel import parse_loss
    from sim.experiment import simulate_stream

    spent: list[tuple[float, float]] = []  # (frame's joint spend, its budget)
    real = decoder.StreamDecoder._decode_frame

    def frame(self: decoder.StreamDecoder, t: int, tick: int | None) -> object:
        out = real(self, t, tick)
        spent.append((self.joint_budget_us - self._joint_left, self.joint_budget_us))
        return out

    monkeypatch.setattr(decoder.StreamDecoder, "_decode_frame", frame)
    m = builtin_motion("walk", 30.0, 12.0)
    cfg = preset("interactive", m.skeleton)
    for seed in (1, 2):
        simulate_stream(m, cfg, parse_loss("ge:0.74,35", seed))
    assert any(s > 0 for s, _ in spent)  # (the heavy frames ran the joint step)
    assert all(0 <= s <= b + 1e-9 for s, b in spent)
    assert {b for _, b in spent} == {decoder.JOINT_SHARE * 1e6 / 30.0}
    rx = StreamReceiver(margin_s=0.0, start_frame=0)
    keys = cfg.layout.keys_from_motion(m)
    encs = [StreamEncoder(cfg.replace(performer=name), i + 1) for i, name in enumerate("ab")]
    for enc in encs:
        for p in enc.config_packets():
            rx.handle(p, 0.0)
    full = decoder.JOINT_SHARE * 1e6 / 30.0
    assert [d.joint_budget_us for d in rx.decoders] == [full] * 2  # (no data yet: no share)
    for t in range(2 * cfg.window + cfg.trail + 2):  # (until both have sent data)
        for enc in encs:
            for p in enc.push(keys[t]):
                rx.handle(p, t / 30.0)
    budgets = [d.joint_budget_us for d in rx.decoders]
    assert len(budgets) == 2 and budgets == [full / 2] * 2


# the fourteenth session's review: a walk's frames, every key lost with one slice (and a
# share ``p_two`` with a second one), estimates 0.4 m off with sigma 0.1 m
def _review_frames(p_two: float):  # type: ignore[no-untyped-def]
    motion = builtin_motion("walk")
    cfg = preset("interactive", motion.skeleton)
    q = cfg.quantizer
    frames = cfg.layout.keys_from_motion(motion)
    rng = np.random.default_rng(7)
    for f in range(0, frames.shape[0], 5):
        keys = q.round_trip(frames[f])
        red = cfg.mother.packed_syndromes(q.to_bits(keys)).transpose(1, 0, 2)
        have = np.zeros((len(cfg.offsets), cfg.n_keys), dtype=bool)
        have[f % 3] = True
        two = rng.random(cfg.n_keys) < p_two
        have[(f + 1) % 3, two] = True
        shift = rng.normal(0, 1, 3)
        est = keys + 0.4 * shift / np.linalg.norm(shift) + rng.normal(0, 0.05, keys.shape)
        yield cfg, keys, red, have, two, est, np.full(keys.shape, 0.1)


def test_keys_taken_back_from_a_frame_the_passes_decoded_whole_reach_the_joint_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every key the first bone check un-recovers is offered to the joint step, also when
    the anchor passes had decoded every key of the call (the review found ``not ok.all()``
    tested before the check: there the check ran only after the step, and 756 of 1692 such
    keys stayed lost)."""
    S = syndromes.SyndromeDecoder
    rej, jnt = S._reject_broken_bones, S._decode_joint
    calls: list[tuple[str, np.ndarray]] = []

    def spy_rej(self, keys, ok, *rest):
        was = ok.copy()
        rej(self, keys, ok, *rest)
        calls.append(("rej", was & ~ok))

    def spy_joint(self, keys, amb, *a):
        calls.append(("joint", amb.copy()))
        return jnt(self, keys, amb, *a)

    monkeypatch.setattr(S, "_reject_broken_bones", spy_rej)
    monkeypatch.setattr(S, "_decode_joint", spy_joint)
    missed = total = 0
    dec = None
    for cfg, _, red, have, _, est, sd in _review_frames(0.0):
        dec = dec or S(cfg)
        calls.clear()
        dec.decode(np.arange(cfg.n_keys, dtype=np.int64), red, have, est, sd)
        kinds = [c[0] for c in calls]
        if "joint" in kinds:  # the check before the step, if it ran: offered to the step
            j = kinds.index("joint")
            for _kind, dropped in calls[:j]:
                total += int(dropped.sum())
                missed += int((dropped & ~calls[j][1]).sum())
        else:  # no step: what the (only) check took back stayed lost
            for _kind, dropped in calls:
                total += int(dropped.sum())
                missed += int(dropped.sum())
    assert missed == 0, (missed, total)


def test_two_slice_keys_are_not_lost_to_a_wrong_neighbour() -> None:
    """A key with two 32-bit slices (EXACT: any two pin a 48-bit key) is right whatever its
    neighbour, so the bone check trusts it (the review found 238 of 1847 taken back with a
    wrong neighbour, and the joint step, whose box is empty for a pinned key, never gave
    them back)."""
    dec = None
    lost_exact = n_exact = 0
    for cfg, _keys, red, have, two, est, sd in _review_frames(0.3):
        dec = dec or syndromes.SyndromeDecoder(cfg)
        res = dec.decode(np.arange(cfg.n_keys, dtype=np.int64), red, have, est, sd)
        n_exact += int(two.sum())
        lost_exact += int((two & ~res.ok).sum())
    assert lost_exact == 0, (lost_exact, n_exact)
