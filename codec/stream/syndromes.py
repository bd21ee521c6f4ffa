"""The ``ildpc`` step of the decoder: lost keys back from the syndromes that arrived for them.

:class:`SyndromeDecoder` takes a frame's lost keys that have redundancy, their interpolated
estimate and its expected error, and returns the keys it could recover and their values.
Two codes (``StreamConfig.syndrome_code``):

* ``ldpc`` (the paper's): each offset's syndrome is decoded alone by BP + OSD on its own
  regular LDPC matrix; where the matrix leaves bits free, a decode is kept only within
  PLAUSIBLE_SIGMAS of the estimate.
* ``rc`` (rate-compatible): every syndrome of a key that arrived is decoded together by the
  ML decoder of :mod:`codec.ldpc.ml`: exact once the slices cover the key, otherwise the
  most likely key of the coset if its posterior reaches ``ML_PARAMS.p_accept``; a key with
  free bits and no estimate is rejected.

ROTATION keys (a root rotation the skeleton's positions cannot fix) are values of the angle
quantiser, with as many bits as a position (the config checks it), decoded with that
quantiser; their error wraps at a full turn when its range is one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..ldpc import LdpcCode
from ..ldpc.ml import (
    AMBIGUOUS,
    EXACT,
    IMPLAUSIBLE,
    INCONSISTENT,
    MAX_BOX_BITS,
    NO_ESTIMATE,
    SKIPPED,
    MlParams,
    coset_box,
    decode_exact_ring,
    decode_ml_prepared,
)
from ._frame_kernels import _bone_anchors, _broken_bones
from ._joint_kernels import _joint_tree
from .config import StreamConfig

FloatArray = NDArray[np.float64]

# A syndrome decode (ldpc) that leaves free bits is kept only within this many sigmas of the
# interpolated estimate (a right decode lands outside it with probability ~2e-9 per value).
PLAUSIBLE_SIGMAS = 6.0
# The rc decoder's search and acceptance (see MlParams; fitted on clips other than the
# evaluation clips: README "Coding gain"). max_candidates is the most a key is given: with
# early decoding, 64 -> 256 took default at 74 %/35 from 18.3 to 16.1 mm on the tuning
# clips (1024: 16.0); a config whose frames would not fit the decode budget so gets fewer,
# down to MIN_CANDIDATES (codec.stream.decoder.rc_candidates).
ML_PARAMS = MlParams(cost_max=30.0, max_candidates=256, nu=4.0, p_accept=0.9, z_max=12.0)
MIN_CANDIDATES = 64
# A decoded key more than this off a rigid bone's length from a known neighbour is
# rejected (SyndromeDecoder._reject_broken_bones; 0: off). Values' unit (metres).
BONE_TOL = 0.01
# The joint step (SyndromeDecoder._decode_joint, codec.stream._joint_kernels): the keys a
# frame's passes left ambiguous are decoded together over their rigid bones. A key's states
# are the JOINT_TOP best members of its coset within JOINT_HALF_WIDTH sigmas, and at least
# JOINT_REACH metres, of its estimate (at most JOINT_MAX_CELLS of them scored:
# codec.ldpc.ml.coset_box), and the rest of them, which match a bone with the log density
# JOINT_OTHER_LOGDENS (a perfect match is 0). Fitted on the tuning clips (thirteenth session,
# README "Joint decoding over the bones"; 0 candidates: off).
JOINT_TOP = 16
JOINT_HALF_WIDTH = 4.0
JOINT_REACH = 1.0
JOINT_MAX_CELLS = 64
JOINT_OTHER_LOGDENS = -8.0
JOINT_MIN_SHARE = 0.6
# The bone check runs on the passes' decodes before the joint step, and the keys it takes
# back join the step (a wrong member the search took off a poor estimate; fourteenth
# session: `default`'s trailing -80, -120, -161 4.58 -> 4.00 mm at 74 %/35 on the tuning
# clips). False: they stay lost, as before.
JOINT_AFTER_BONES = True
# Modelled time of the joint step (decoder.recover_budget's units): per bone between two
# keys it decodes, per pair of their states (both passes of the tree; 0.021 measured).
JOINT_US_PER_PAIR = 0.025
# Keys decoded in a pass correct the estimates of the keys that failed in it by their
# median estimate error (SyndromeDecoder._shift_estimates), from SHIFT_MIN_KEYS decoded keys
# on; the new sigma is SHIFT_SIGMA_SCALE times the robust spread of those errors, but at
# least SHIFT_SIGMA_FLOOR of the old one (tuning clips, 12 seeds, 74 %/35: scale 1 / 2 / 4 /
# 8 gave 11.1 / 10.9 / 10.5 / 10.4 mm, no shift 11.7; the floor 0.5 kept 10.3 mm with the
# fewest wrong decodes).
SHIFT_ESTIMATES = True
SHIFT_MIN_KEYS = 3
SHIFT_SIGMA_SCALE = 4.0
SHIFT_SIGMA_FLOOR = 0.5
# A bone of a joint with position channels is rigid once LEARN_FRAMES received frames kept
# its length within LEARN_TOL (metres: two quantised ends, at 0.5 mm steps, move it < 1 mm).
LEARN_FRAMES = 5
LEARN_TOL = 0.003
# Passes of rc decoding in a frame: keys recovered in one anchor their neighbours in the next.
ANCHOR_PASSES = 3
# ...and the later passes are paid from the first one's budget, so a frame spends at most
# its budget in all (thirteenth session: before, the retries came on top, and a frame under
# heavy loss spent up to 1.12x its budget in the model, `interactive` on the evaluation
# clips at 74 %/35; on the tuning clips the switch moved only `interactive` at 74 %/35,
# 111.78 -> 112.56 mm, 12 seeds)
CHARGE_RETRIES = True
# The expected error of the interpolation is scaled by this for the ML likelihood.
ML_SIGMA_SCALE = 1.0
# Modelled time to decode one key with rc (decoder.recover_budget): the stacked solve, and
# at worst max_candidates candidates scored (~0.25 us each; 59 us a key at 256 measured),
# on the reference machine.
KEY_US_BASE = 4.0
US_PER_CANDIDATE = 0.25


def key_us_rc(max_candidates: int) -> float:
    """Modelled worst time (us) to decode one rc key searching ``max_candidates``: the
    search scores one more before it knows it has too many (the kernel's worst case)."""
    return KEY_US_BASE + US_PER_CANDIDATE * (max_candidates + 1)


@dataclass
class Recovered:
    ok: NDArray[np.bool_]  # (L,) which keys were recovered
    values: FloatArray  # (L, 3) their values (rows where ok)
    attempts: int  # decodes run
    failures: int  # decodes that gave nothing
    # (L,) recovered keys whose free bits the estimate chose (ML, or ldpc short of full
    # rank): a genuine key that comes later may show them wrong
    guess: NDArray[np.bool_]
    spent_us: float = 0.0  # rc with a budget: what its passes cost in the time model
    skipped: int = 0  # rc with a budget: keys its first pass could not pay for (not tried)
    joint_us: float = 0.0  # rc: what its joint step cost in the time model (its own budget)


class SyndromeDecoder:
    """Decodes lost keys of ``config`` (``ildpc``) from their syndromes."""

    def __init__(self, config: StreamConfig, max_candidates: int | None = None) -> None:
        self.config = c = config
        # rc: the search's size (at most ML_PARAMS'; the decoder fits it to its budget)
        most = ML_PARAMS.max_candidates
        size = most if max_candidates is None else max(1, min(max_candidates, most))
        self.ml_params = replace(ML_PARAMS, max_candidates=size)
        self.rot = c.layout.is_rotation()
        tq, aq = c.quantizer, c.angle_quantizer
        self.is_float = tq.kind == "float32"
        # per key: lo, step and wrap period of its quantiser (period: angles over a full turn)
        quant = np.empty((c.n_keys, 3))
        quant[:] = [tq.lo, tq.step, 0.0]
        turn = aq.kind == "fixed" and abs((aq.hi - aq.lo) - 360.0) < 1e-9
        quant[self.rot] = [aq.lo, aq.step, 360.0 if turn else 0.0]
        self.quant = quant
        self.turn = turn
        self.llr_s = 0.0  # seconds spent on LLRs, for the decoder's stage timers
        # rigid bones between keys (side information for rc): a TRANSLATION key's nearest
        # keyed ancestor, when the joint has no position channel (its offset is fixed); a
        # joint with position channels may move against its parent, and its bone counts
        # only once the received frames show it rigid (observe)
        sk, lay = c.skeleton, c.layout
        key_of = {j: i for i, (j, t) in enumerate(zip(lay.joints, lay.types)) if not self.rot[i]}
        self.parent = np.full(c.n_keys, -1, dtype=np.int64)
        self.bone = np.zeros(c.n_keys)
        cand_child, cand_parent = [], []
        for i, j in enumerate(lay.joints):
            if self.rot[i] or sk.parents[j] < 0:
                continue
            p = sk.parents[j]
            while p >= 0 and p not in key_of:
                p = sk.parents[p]
            if p < 0:
                continue
            if sk.has_position(j):
                cand_child.append(i)
                cand_parent.append(key_of[p])
            else:
                self.parent[i] = key_of[p]
                self.bone[i] = float(np.linalg.norm(sk.offsets[j]))
        # bones to learn: their length's count, sum, least and most over received frames
        self._learn_c = np.array(cand_child, dtype=np.int64)
        self._learn_p = np.array(cand_parent, dtype=np.int64)
        self._learn_n = np.zeros(len(cand_child), dtype=np.int64)
        self._learn_sum = np.zeros(len(cand_child))
        self._learn_lo = np.full(len(cand_child), np.inf)
        self._learn_hi = np.full(len(cand_child), -np.inf)
        # a bone's length moves by up to 2 sqrt(3) steps with its quantised ends: a coarse
        # quantiser (a config from the link) widens both tolerances
        wobble = 2.0 * np.sqrt(3.0) * (tq.step if tq.kind == "fixed" else 0.0)
        self._bone_tol = max(BONE_TOL, 2.0 * wobble)
        self._learn_tol = max(LEARN_TOL, wobble)
        self._set_bones()
        # rc, laid out once for the kernel (codec.ldpc.ml.decode_ml_prepared): the quantiser
        # in steps, the LLRs' column order, the slices that pin a key down (no LLRs needed)
        step = np.where(quant[:, 1] > 0, quant[:, 1], 1.0)
        self._lo = np.ascontiguousarray(quant[:, 0])
        self._step = step
        self._period = np.where(quant[:, 1] > 0, quant[:, 2] / step, 0.0)
        self._need = c.n_keys + 1  # (ldpc: every key with an estimate takes LLRs)
        if c.has_mother:
            self._inv_perm = np.argsort(c.mother.perm)
            if c.mother.pins:  # (else every slice in leaves bits free: LLRs needed)
                self._need = c.mother.slices_for_exact

    def _set_bones(self) -> None:
        """The children lists the anchors read, from ``parent``."""
        k = self.config.n_keys
        self.children = [np.flatnonzero(self.parent == i) for i in range(k)]
        self._bone_child = np.flatnonzero(self.parent >= 0)  # each rigid bone by its child
        self._child_ptr = np.cumsum([0] + [len(ch) for ch in self.children]).astype(np.int64)
        self._child_idx = np.concatenate([np.zeros(0, np.int64), *self.children]).astype(np.int64)
        # the joint step needs a bone between two keys, rc, and fixed-point values of at
        # most MAX_BOX_BITS bits (codec.ldpc.ml.coset_box walks their codes)
        q = self.config.quantizer
        self._joint_bones = (
            len(self._bone_child) > 0
            and self.config.has_mother
            and q.kind == "fixed"
            and q.bits <= MAX_BOX_BITS
        )

    def observe(self, values: FloatArray, received: NDArray[np.bool_]) -> None:
        """Learn the bones of joints with position channels from a frame's received keys
        ``values (K, 3)`` (``received (K,)``): a bone whose length stayed within
        LEARN_TOL over LEARN_FRAMES frames where both its ends arrived is used as rigid
        (the shared 85_14-neo declares a position channel on every joint, all of them
        constant); one that moves more is dropped for good."""
        if not len(self._learn_c):
            return
        c, p = self._learn_c, self._learn_p
        both = received[c] & received[p] & (self._learn_n >= 0)
        if not both.any():
            return
        length = np.linalg.norm(values[c[both]] - values[p[both]], axis=1)
        self._learn_n[both] += 1
        self._learn_sum[both] += length
        self._learn_lo[both] = np.minimum(self._learn_lo[both], length)
        self._learn_hi[both] = np.maximum(self._learn_hi[both], length)
        spread = self._learn_hi - self._learn_lo
        broken = (self._learn_n > 0) & (spread > self._learn_tol)
        ready = (self._learn_n >= LEARN_FRAMES) & ~broken
        changed = False
        if broken.any():
            changed |= bool((self.parent[c[broken]] >= 0).any())
            self.parent[c[broken]] = -1
            self._learn_n[broken] = -1  # (never again)
        new = ready & (self.parent[c] < 0)
        if new.any():
            self.parent[c[new]] = p[new]
            self.bone[c[new]] = self._learn_sum[new] / self._learn_n[new]
            changed = True
        if changed:
            self._set_bones()

    def decode(
        self,
        keys: NDArray[np.int64],
        red: NDArray[np.uint8],
        have: NDArray[np.bool_],
        est: FloatArray,
        sigma: FloatArray,
        known: NDArray[np.bool_] | None = None,
        frame: FloatArray | None = None,
        budget_us: float = math.inf,
        joint_us: float = math.inf,
    ) -> Recovered:
        """Recover keys ``keys (L,)`` from ``red (n_off, L, bytes)``, the syndromes of each
        offset (read where ``have (n_off, L)`` is set), and the estimate ``est (L, 3)`` (NaN
        rows: none) with its expected error ``sigma (L, 3)`` (floors applied). ``known
        (K,)`` and ``frame (K, 3)``: the frame's keys known so far (rc: a known joint a rigid
        bone away from a lost one constrains it). ``budget_us`` (rc): what the first pass may
        spend in the time model (KEY_US_BASE a key, US_PER_CANDIDATE a candidate scored),
        the keys its slices pin down first, then the rest in order; a key is tried only if
        the budget pays for its worst case (the rest are skipped and stay lost)."""
        ok_est: NDArray[np.bool_] = np.asarray(~np.isnan(est).any(axis=1))
        est = np.where(ok_est[:, None], est, 0.0)
        sigma = np.where(ok_est[:, None], sigma, 1.0)
        rot = self.rot[keys]
        if self.turn and rot.any():
            # an angle estimate may be unwrapped past the range: bring it back in
            est[rot] = (est[rot] + 180.0) % 360.0 - 180.0
        t_llr = time.perf_counter()
        # no neighbour at all: the prior is flat over the range, every bit is 50/50 (LLR 0);
        # a key its syndromes pin down (rc) needs none either (its LLRs are never read)
        llr = np.zeros((len(keys), self.config.key_bits))
        want = ok_est & (have.sum(axis=0) < self._need)
        tq, aq = self.config.quantizer, self.config.angle_quantizer
        pos_rows, rot_rows = want & ~rot, want & rot
        if pos_rows.any():
            llr[pos_rows] = tq.llrs(est[pos_rows], sigma[pos_rows])
        if rot_rows.any():
            llr[rot_rows] = aq.llrs(est[rot_rows], sigma[rot_rows])
        self.llr_s += time.perf_counter() - t_llr
        if self.config.has_mother:
            if known is None or frame is None:
                known, frame = np.zeros(self.config.n_keys, dtype=bool), np.zeros((0, 3))
            return self._decode_rc(
                keys, red, have, est, sigma, llr, ok_est, known, frame, budget_us, joint_us
            )  # fmt: skip
        return self._decode_ldpc(keys, red, have, est, sigma, llr)

    def decode_exact_ring(
        self,
        red: NDArray[np.uint8],
        red_have: NDArray[np.bool_],
        known: NDArray[np.bool_],
        need: int,
        slots: NDArray[np.int64],
        key_ids: NDArray[np.int64],
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray, int]:
        """``rc``: the keys ``key_ids`` whose syndromes leave no bit free (exact without an
        estimate), of every ring slot in ``slots``, in one kernel call (a decoder's ring:
        ``red (R, n_off, K, bytes)``, ``red_have (R, n_off, K)``, ``known (R, K)``; keys
        known, or with fewer than ``need`` syndromes, are skipped). Returns the slot, key and
        value of each key recovered, and the keys tried."""
        sl, ks, bits, tried = decode_exact_ring(
            self.config.mother, red, red_have, known, need, slots, key_ids
        )
        vals = self._values(ks, bits)
        good = np.isfinite(vals).all(axis=1)
        return sl[good], ks[good], vals[good], tried

    def _values(self, keys: NDArray[np.int64], bits: NDArray[np.uint8]) -> FloatArray:
        rot = self.rot[keys]
        out = np.empty((len(keys), 3))
        tq, aq = self.config.quantizer, self.config.angle_quantizer
        with np.errstate(invalid="ignore", over="ignore"):
            if (~rot).any():
                out[~rot] = tq.from_bits(bits[~rot])
            if rot.any():
                out[rot] = aq.from_bits(bits[rot])
        return out

    def warm_up(self) -> None:
        """Compile (or load) the rc step's own kernels beyond the ML kernel's (which the
        mother code warms): the bone anchors (scripts/cold_start.py found them compiling
        inside the first ``default`` stream's playout, a 0.28 s frame on an empty cache)."""
        if self.config.has_mother:
            k = self.config.n_keys
            self._anchors(np.zeros(1, dtype=np.int64), np.zeros(k, dtype=bool), np.zeros((k, 3)))
            q = self.config.quantizer
            if q.kind == "fixed" and q.bits <= MAX_BOX_BITS:
                # ...and the joint step's two (its first frame took 35 ms loading them)
                self._warm_joint()

    def _warm_joint(self) -> None:
        c = self.config
        two = np.arange(2, dtype=np.int64)
        have = np.ones((len(c.offsets), 2), dtype=bool)
        red = np.zeros((len(c.offsets), 2, -(-c.syndrome_bits // 8)), dtype=np.uint8)
        keys = np.zeros(2, dtype=np.int64)
        est, sig = np.zeros((2, 3)), np.ones((2, 3))
        box = coset_box(
            c.mother, have, red, two, keys, est, sig, self._lo, self._step, np.ones(2, bool),
            c.key_bits // 3, self.ml_params, np.zeros((2, 2, 3)), np.zeros((2, 2)),
            np.zeros(2, dtype=np.int64), JOINT_HALF_WIDTH, 1, 1, JOINT_REACH,
        )  # fmt: skip
        _joint_tree(
            box.v, np.zeros((2, 2)), box.n, np.array([-1, 0]), np.ones(2), two, 0.002, 4.0,
            JOINT_OTHER_LOGDENS, np.empty(2, dtype=np.int64), np.empty(2),
        )  # fmt: skip

    def _anchors(
        self, keys: NDArray[np.int64], known: NDArray[np.bool_], frame: FloatArray
    ) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
        """Up to two known joints a rigid bone away from each key: its parent, then children."""
        n = len(keys)
        anc, alen = np.zeros((n, 2, 3)), np.zeros((n, 2))
        cnt = np.zeros(n, dtype=np.int64)
        _bone_anchors(
            keys, known, frame, self.parent, self.bone, self._child_ptr, self._child_idx,
            anc, alen, cnt,
        )  # fmt: skip
        if not np.isfinite(anc).all():
            raise InputError("anchors must be finite")
        return anc, alen, cnt

    def _decode_rc(
        self,
        keys: NDArray[np.int64],
        red: NDArray[np.uint8],
        have: NDArray[np.bool_],
        est: FloatArray,
        sigma: FloatArray,
        llr: FloatArray,
        ok_est: NDArray[np.bool_],
        known: NDArray[np.bool_],
        frame: FloatArray,
        budget_us: float = math.inf,
        joint_us: float = math.inf,
    ) -> Recovered:
        code = self.config.mother
        ok = np.zeros(len(keys), dtype=bool)
        values = np.zeros((len(keys), 3))
        rows = np.flatnonzero(have.any(axis=0))
        if not len(rows):
            return Recovered(ok, values, 0, 0, ok.copy())
        # the kernel tries keys in this order while the budget lasts: pinned ones first
        rows = rows[np.argsort(have[:, rows].sum(axis=0) < self._need, kind="stable")]
        # laid out once for every pass: the kernel's bit order, estimates 0 and sigmas 1
        # where there is none (as decode_ml does)
        red = np.ascontiguousarray(red, dtype=np.uint8)
        have = np.ascontiguousarray(have, dtype=np.bool_)
        llr_a = np.ascontiguousarray(llr[:, self._inv_perm])  # (fancy indexing: F order)
        sig = np.where(ok_est[:, None], sigma * ML_SIGMA_SCALE, 1.0)
        est = np.where(ok_est[:, None], est, 0.0)
        if not (np.isfinite(est).all() and np.isfinite(sig).all() and (sig > 0).all()):
            raise InputError("llr, est and sigma must be finite (sigma > 0) where usable")
        vbits, is_float = self.config.key_bits // 3, self.is_float
        known = known.copy()
        frame = frame.copy() if len(frame) else np.zeros((self.config.n_keys, 3))
        tried = np.full(len(keys), -1, dtype=np.int64)  # anchors a key was last tried with
        guess = np.zeros(len(keys), dtype=bool)
        spent, skipped, attempted = 0.0, 0, 0
        status = np.full(len(keys), SKIPPED, dtype=np.int8)  # each key's last search
        joint = 0.0
        for n_pass in range(ANCHOR_PASSES):
            kr = keys[rows]
            anc, alen, cnt = self._anchors(kr, known, frame)
            # (retries of keys that gained an anchor or a shifted estimate are paid from
            # what the earlier passes left)
            res = decode_ml_prepared(
                code, have, red, rows, keys, llr_a, est, sig, self._lo, self._step,
                self._period, ok_est, vbits, is_float, self.ml_params, anc, alen, cnt,
                budget_us - spent if CHARGE_RETRIES or n_pass == 0 else math.inf,
                KEY_US_BASE, US_PER_CANDIDATE,
            )  # fmt: skip
            status[rows] = np.where(res.status == SKIPPED, status[rows], res.status)
            n_skipped = int((res.status == SKIPPED).sum())
            spent += res.spent_us
            if n_pass == 0:
                skipped = n_skipped
            attempted += len(rows) - n_skipped
            tried[rows] = cnt
            vals = self._values(kr, res.bits)
            good = res.ok & np.isfinite(vals).all(axis=1)
            ok[rows[good]] = True
            values[rows[good]] = vals[good]
            guess[rows[good]] = res.status[good] != EXACT
            if not good.any():
                break
            known[keys[rows[good]]] = True
            frame[keys[rows[good]]] = vals[good]
            # again: keys that failed and now have more known joints beside them
            gave_up = (res.status == INCONSISTENT) | (res.status == NO_ESTIMATE)
            retry = rows[~good & ~gave_up & (res.status != SKIPPED)]
            if not len(retry):
                break
            _, _, now = self._anchors(keys[retry], known, frame)
            told = good & ok_est[rows]  # (a key decoded without an estimate says nothing)
            moved = self._shift_estimates(keys, rows[told], vals[told], retry, est, sig, llr_a)
            rows = retry[(now > tried[retry]) | moved]
            if not len(rows):
                break
        joint_on = self._joint_bones and JOINT_TOP > 0
        if joint_on and JOINT_AFTER_BONES and BONE_TOL > 0 and ok.any():
            was = ok.copy()
            self._reject_broken_bones(keys, ok, values, known, frame, guess)
            dropped = was & ~ok
            known[keys[dropped]] = False
            guess[dropped] = False
            status[dropped] = IMPLAUSIBLE
        if joint_on and not ok.all():
            amb = ~ok & ((status == AMBIGUOUS) | (status == IMPLAUSIBLE)) & ~self.rot[keys]
            inputs = (have, red, est, sig, ok_est, known, frame)
            joint = self._decode_joint(keys, amb, inputs, ok, values, guess, joint_us)
        if BONE_TOL > 0 and ok.any():
            self._reject_broken_bones(keys, ok, values, known, frame, guess)
        # (every decode that gave nothing: a key retried and recovered failed once before)
        failed = attempted - int(ok.sum())
        return Recovered(ok, values, attempted, failed, guess, spent, skipped, joint)

    def _decode_joint(
        self,
        keys: NDArray[np.int64],
        ambiguous: NDArray[np.bool_],
        inputs: tuple[Any, ...],
        ok: NDArray[np.bool_],
        values: FloatArray,
        guess: NDArray[np.bool_],
        budget_us: float,
    ) -> float:
        """Decode (in place) the ``ambiguous`` keys of this call together over the rigid
        bones between them (codec.stream._joint_kernels). ``inputs``: the call's slices,
        estimates and known keys as the passes saw them last. A key's states are its
        coset's members near its estimate (codec.ldpc.ml.coset_box, scored with its known
        anchors) and the rest; it takes its most probable member where that posterior
        reaches p_accept and a bone ties it to another of these keys. Returns what it cost
        in the time model (nothing, and no key decoded, when the budget cannot pay)."""
        # the keys a bone ties to another of them, then those the budget pays for, in key
        # order (root and trunk first): a key's search of its box, and the tree over its
        # bone to its parent
        node = np.flatnonzero(ambiguous)
        node = node[self._tied(keys[node])]
        t = JOINT_TOP
        per_key = key_us_rc(JOINT_MAX_CELLS) + JOINT_US_PER_PAIR * 2 * (t + 1) ** 2
        node = node[: int(budget_us // per_key) if budget_us < math.inf else None]
        if len(node) < 2:
            return 0.0
        nk = keys[node]
        index = np.full(self.config.n_keys, -1, dtype=np.int64)
        index[nk] = np.arange(len(node))
        has_par = self.parent[nk] >= 0
        par = np.where(has_par, index[np.where(has_par, self.parent[nk], 0)], -1)
        tied = par >= 0
        tied[par[tied]] = True
        if not tied.any():
            return 0.0
        cost = len(node) * key_us_rc(JOINT_MAX_CELLS)
        cost += JOINT_US_PER_PAIR * 2 * int((par >= 0).sum()) * (t + 1) ** 2
        have, red, est, sig, ok_est, known, frame = inputs
        anc, alen, cnt = self._anchors(nk, known, frame)
        box = coset_box(
            self.config.mother, have, red, node, keys, est, sig, self._lo, self._step,
            ok_est, self.config.key_bits // 3, self.ml_params, anc, alen, cnt,
            JOINT_HALF_WIDTH, JOINT_MAX_CELLS, t, JOINT_REACH,
        )  # fmt: skip
        # parents before children: key order is (a translation key's parent key is an
        # earlier joint's, KeyLayout.build), and the nodes are in key order
        order = np.arange(len(node), dtype=np.int64)
        unary = np.full((len(node), t + 1), -np.inf)
        unary[:, :t] = box.s
        kept = np.logaddexp.reduce(box.s, axis=1)
        rest = box.lse > kept + 1e-12
        unary[rest, t] = box.lse[rest] + np.log1p(-np.exp(kept[rest] - box.lse[rest]))
        unary[box.n == 0, t] = 0.0  # (no candidate: the key constrains nothing)
        best = np.empty(len(node), dtype=np.int64)
        post = np.empty(len(node))
        _joint_tree(
            box.v, unary, box.n, par, self.bone[nk], order, float(self.ml_params.bone_sd),
            float(self.ml_params.nu), JOINT_OTHER_LOGDENS, best, post,
        )  # fmt: skip
        took = tied & (best < t) & (post >= self.ml_params.p_accept)
        took &= self._supported(took, box.v[np.arange(len(node)), np.minimum(best, t - 1)], par,
                                self.bone[nk], anc, alen, cnt)  # fmt: skip
        take = np.flatnonzero(took)
        if len(take) < JOINT_MIN_SHARE * len(node):
            take = take[:0]
        if len(take):
            vals = self._values(keys[node[take]], box.bits(self.config.mother, take, best[take]))
            fine = np.isfinite(vals).all(axis=1)
            rows = node[take[fine]]
            ok[rows] = True
            values[rows] = vals[fine]
            guess[rows] = True
        return cost

    def _tied(self, keys: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Which of ``keys`` a rigid bone ties to another of them."""
        among = np.zeros(self.config.n_keys, dtype=bool)
        among[keys] = True
        par = self.parent[keys]
        tied = (par >= 0) & among[np.maximum(par, 0)]
        child_of = np.zeros(self.config.n_keys, dtype=bool)
        child_of[par[tied]] = True
        return np.asarray(tied | child_of[keys])

    def _supported(
        self,
        took: NDArray[np.bool_],
        vals: FloatArray,
        par: NDArray[np.int64],
        bone: FloatArray,
        anc: FloatArray,
        alen: FloatArray,
        cnt: NDArray[np.int64],
    ) -> NDArray[np.bool_]:
        """Of the joint step's keys ``took`` (values ``vals``, tree ``par``), those a bone
        holds within the bone check's tolerance to another taken key or to a known anchor,
        again until none drops out: a key whose neighbours all went to the other state
        (their truth outside their boxes) has nothing but its own estimate for it, which its
        search had found too poor."""
        ok = took.copy()
        tol = self._bone_tol
        d_anc = np.abs(np.linalg.norm(vals[:, None, :] - anc, axis=2) - alen)  # (n, 2)
        by_anchor = ((d_anc <= tol) & (np.arange(2)[None, :] < cnt[:, None])).any(axis=1)
        has_par = par >= 0
        p = np.maximum(par, 0)
        d_par = np.abs(np.linalg.norm(vals - vals[p], axis=1) - bone)
        holds = has_par & (d_par <= tol)  # child i's bone to its parent holds
        while True:
            up = holds & ok & ok[p]  # i held by its parent, and the parent by i
            held = by_anchor | up
            np.logical_or.at(held, p[up], True)
            new = ok & held
            if (new == ok).all():
                return new
            ok = new

    def _shift_estimates(
        self,
        keys: NDArray[np.int64],
        done: NDArray[np.int64],
        done_vals: FloatArray,
        retry: NDArray[np.int64],
        est: FloatArray,
        sig: FloatArray,
        llr_a: FloatArray,
    ) -> NDArray[np.bool_]:
        """Correct the estimates of the keys ``retry`` (in place, with their sigmas and LLRs)
        by the error the estimate of the keys just decoded (``done``, values ``done_vals``)
        turned out to have: in an outage the interpolation's error is mostly the body's
        own motion, common to its joints, so the median error of the decoded keys moves the
        others' estimates, and the spread of those errors about it bounds their sigma.
        Returns which of ``retry`` moved."""
        moved = np.zeros(len(retry), dtype=bool)
        pos = ~self.rot[keys[done]]
        if not SHIFT_ESTIMATES or pos.sum() < SHIFT_MIN_KEYS:
            return moved
        err = done_vals[pos] - est[done[pos]]
        delta = np.median(err, axis=0)
        spread = 1.4826 * np.median(np.abs(err - delta), axis=0)  # robust sd
        movable = ~self.rot[keys[retry]]
        r = retry[movable]
        if not len(r) or np.abs(delta).max() < 0.5 * sig[r].min():
            return moved
        floor = np.maximum(SHIFT_SIGMA_FLOOR * sig[r], self._step[keys[r]][:, None])
        new_sig = np.minimum(sig[r], np.maximum(SHIFT_SIGMA_SCALE * spread, floor))
        est[r] += delta
        sig[r] = new_sig
        tq = self.config.quantizer
        llr_a[r] = tq.llrs(est[r], sig[r])[:, self._inv_perm]
        return movable

    def _reject_broken_bones(
        self,
        keys: NDArray[np.int64],
        ok: NDArray[np.bool_],
        values: FloatArray,
        known: NDArray[np.bool_],
        frame: FloatArray,
        guess: NDArray[np.bool_],
    ) -> None:
        """Un-recover (in place) every decoded key that lies more than BONE_TOL (wider for a
        coarse quantiser) off a rigid bone's length from a known joint of its frame, and
        that joint too if it was decoded here: one of the two is wrong (a joint known before
        the call, received or recovered, is trusted, and so is a key its slices pinned here,
        not ``guess``: exact whatever its neighbour; ``known`` and ``frame`` hold the keys
        the passes decoded). A key decoded before its neighbour was known had no anchor;
        measured on 85_14-neo at 74 %/35, half of the wrong decodes broke a bone by more
        than 3 cm, against 8 of 8711 right ones; on the tuning clips it took the wrong share
        of `default` from 0.10 % to 0.02 % and MPJPE down at every point."""
        bad = np.empty(len(keys), dtype=bool)
        exact = ok & ~guess
        known = known.copy()
        known[keys[exact]] = True
        frame = frame.copy()
        frame[keys[exact]] = values[exact]
        _broken_bones(
            keys, ok & guess, values, known, frame, self._bone_child, self.parent, self.bone,
            self._bone_tol, bad,
        )  # fmt: skip
        ok &= ~bad

    def _decode_ldpc(
        self,
        keys: NDArray[np.int64],
        red: NDArray[np.uint8],
        have: NDArray[np.bool_],
        est: FloatArray,
        sigma: FloatArray,
        llr: FloatArray,
    ) -> Recovered:
        ok = np.zeros(len(keys), dtype=bool)
        guess = np.zeros(len(keys), dtype=bool)
        values = np.zeros((len(keys), 3))
        attempts = failures = 0
        step = np.where(self.rot[keys], self.config.angle_quantizer.step, self.quant[keys, 1])
        for i, slot_code in enumerate(self.config.codes):
            code = cast(LdpcCode, slot_code)
            sel = have[i] & ~ok
            if not sel.any():
                continue
            rows = np.flatnonzero(sel)
            z = np.unpackbits(red[i, rows], axis=1)[:, : code.m]
            res = code.decode(llr[rows], z)
            attempts += len(rows)
            good = np.asarray(res.ok, dtype=bool).copy()
            decoded = self._values(keys[rows], res.bits)
            good &= np.isfinite(decoded).all(axis=1)
            if code.rank < code.k:
                # the syndrome leaves k - rank bits free: a wrong solution is possible, and it
                # lands far from the estimate far more often than the right one does
                err = np.abs(decoded - est[rows])
                lim = PLAUSIBLE_SIGMAS * sigma[rows] + 2 * step[rows, None]
                good &= np.all(err <= lim, axis=1)
            failures += int((~good).sum())
            ok[rows[good]] = True
            values[rows[good]] = decoded[good]
            guess[rows[good]] = code.rank < code.k
        return Recovered(ok, values, attempts, failures, guess)
