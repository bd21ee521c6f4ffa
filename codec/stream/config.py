"""The stream config: everything both ends must agree on, its wire form, and the presets."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
import numbers
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from ..curves import REFERENCE_FPS  # the presets were tuned at the error model's rate
from ..errors import ConfigError, FragmentError
from ..interleave import KINDS, Schedule
from ..ldpc import LdpcCode, LdpcParams
from ..ldpc.mother import MAX_K as MAX_RC_BITS
from ..ldpc.mother import RateCompatibleCode, SyndromeSlice
from ..quantize import Quantizer
from ..skeleton import Skeleton
from ..wire import (
    FEC_HEAD,
    MAX_KEYS,
    MAX_REDUNDANCY_OFFSETS,
    PACKET_OVERHEAD,
    ConfigBlob,
    FragmentLayout,
    key_time_modulus,
)
from .fec import FecLayout
from .keys import KeyLayout
from .schema import (
    MAX_COLUMN_WEIGHT,
    MAX_FPS,
    MAX_LATENCY_FRAMES,
    MAX_NAME_CHARS,
    MAX_PACKET_SIZE,
    MAX_SEED,
    MAX_TRAIL,
    MAX_WINDOW,
    MIN_FPS,
    SYNDROME_CODES,
    check_config_dict,
)

STRATEGIES = ("simple", "interleaved", "ildpc", "duplicate", "fec")


@dataclass(frozen=True, eq=False)
class StreamConfig:
    """Parameters of one stream.

    Parameters
    ----------
    skeleton : the joint tree both ends use
    fps : frame rate
    strategy : ``simple`` / ``interleaved`` (the paper's baselines: no redundancy),
        ``ildpc`` (syndromes of frame t + D_L), ``duplicate`` (a copy of frame t + D_L's keys),
        ``fec`` (zfec parity packets over each interleaving block: :mod:`codec.stream.fec`)
    representation : ``positions`` (the IK representation) or ``fk`` (local rotations)
    interleaver, window : kind and length ``D_I`` (frames) of the interleaver
    offsets : the ``D_L`` of each redundancy stream, each <= max(window, 1)... see ``validate``
    syndrome_bits : ``m``, syndrome bits per key and offset (``ildpc``), check bits included
    check_bits : dense verification rows inside ``m`` (``ldpc`` code only)
    syndrome_code : ``ildpc``: ``ldpc`` (the paper's: one regular LDPC matrix per offset,
        each syndrome decoded alone by BP + OSD) or ``rc`` (rate-compatible: the offsets'
        syndromes are row slices of one mother matrix that stack to full rank, and all that
        arrived for a key are decoded together by ML: :mod:`codec.ldpc.mother`); left out
        of the wire form when ``ldpc``
    quantizer : values of TRANSLATION keys (metres); ``angle_quantizer``: ROTATION keys (degrees)
    code_seed, column_weight : the LDPC construction
    max_packet_size : largest packet the transport carries (64 for CAN FD, ~1200 for UDP)
    name : the preset this came from, for reports
    performer : who the stream shows (``send --performer``), so a receiver of several
        senders can tell them apart; ``""``: unnamed (left out of the wire form, so the
        config of an unnamed stream and its hash are what they were before the field)
    fec_parity : ``fec``: parity packets per block, in percent of its data packets (left
        out of the wire form for the other strategies, where it is 0)
    """

    skeleton: Skeleton
    fps: float = 30.0
    strategy: str = "ildpc"
    representation: str = "positions"
    interleaver: str = "random"
    window: int = 90
    offsets: tuple[int, ...] = (15,)
    syndrome_bits: int = 96
    check_bits: int = 0
    quantizer: Quantizer = field(default_factory=lambda: Quantizer("float32"))
    angle_quantizer: Quantizer = field(default_factory=lambda: Quantizer("float32"))
    code_seed: int = 1
    column_weight: int = 3
    max_packet_size: int = 1200
    name: str = "custom"
    performer: str = ""
    fec_parity: int = 0
    syndrome_code: str = "ldpc"

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ConfigError(
                f"unknown strategy {self.strategy!r}; expected one of {', '.join(STRATEGIES)}"
            )
        if self.interleaver not in KINDS:
            raise ConfigError(f"unknown interleaver {self.interleaver!r}")
        if not MIN_FPS <= self.fps <= MAX_FPS:
            raise ConfigError(f"fps must be in [{MIN_FPS:g}, {MAX_FPS:g}], got {self.fps}")
        if not 1 <= self.window <= MAX_WINDOW:
            raise ConfigError(
                f"interleaving window must be in [1, {MAX_WINDOW}] frames, got {self.window}"
            )
        if not 1 <= self.column_weight <= MAX_COLUMN_WEIGHT:
            raise ConfigError(
                f"column_weight must be in [1, {MAX_COLUMN_WEIGHT}], got {self.column_weight}"
            )
        if not 0 <= self.code_seed <= MAX_SEED:
            raise ConfigError(f"code_seed must be in [0, {MAX_SEED}], got {self.code_seed}")
        if self.max_packet_size > MAX_PACKET_SIZE:
            raise ConfigError(
                f"max_packet_size {self.max_packet_size} exceeds a UDP datagram ({MAX_PACKET_SIZE})"
            )
        redundant = self.strategy in ("ildpc", "duplicate")
        if redundant and not self.offsets:
            raise ConfigError(f"strategy {self.strategy} needs at least one offset D_L")
        if not redundant and self.offsets:
            object.__setattr__(self, "offsets", ())
        if self.strategy != "fec" and self.fec_parity:
            raise ConfigError(f"fec_parity applies to strategy fec only, got {self.strategy}")
        if self.offsets and min(self.offsets) < 0 < max(self.offsets):
            raise ConfigError(
                f"offsets {list(self.offsets)} mix signs: all lead the data (D_L > 0, the "
                "paper's) or all trail it (D_L < 0)"
            )
        for d in self.offsets:
            if d < 0:  # trailing: frame t carries frame t - |d|'s redundancy, any window
                if not 1 <= -d <= MAX_TRAIL:
                    raise ConfigError(f"a trailing offset D_L={d} must be in [-{MAX_TRAIL}, -1]")
                continue
            if not 1 <= d <= max(self.window, 255):
                raise ConfigError(f"offset D_L={d} must be in [1, D_I] (D_I={self.window})")
            if self.window > 1 and d > self.window:
                raise ConfigError(
                    f"offset D_L={d} exceeds the interleaving window D_I="
                    f"{self.window} (the paper's constraint D_L <= D_I)"
                )
        if self.latency_frames > MAX_LATENCY_FRAMES:
            raise ConfigError(
                f"delay of {self.latency_frames} frames (2 D_I + |D_L| - 1) exceeds the "
                f"{MAX_LATENCY_FRAMES} a receiver takes"
            )
        if (
            len(set(self.offsets)) != len(self.offsets)
            or len(self.offsets) > MAX_REDUNDANCY_OFFSETS
        ):
            raise ConfigError(f"offsets must be distinct, at most {MAX_REDUNDANCY_OFFSETS}")
        if self.n_keys > MAX_KEYS:
            raise ConfigError(
                f"the skeleton needs {self.n_keys} keys; a stream carries at most {MAX_KEYS}"
            )
        if self.syndrome_code not in SYNDROME_CODES:
            raise ConfigError(
                f"unknown syndrome_code {self.syndrome_code!r}; expected one of "
                f"{', '.join(SYNDROME_CODES)}"
            )
        if self.strategy != "ildpc" and self.syndrome_code != "ldpc":
            # as offsets for strategies without redundancy: a config derived from an ildpc
            # one (a genie, a copy baseline) keeps no syndrome code it has no use for
            object.__setattr__(self, "syndrome_code", "ldpc")
        if self.strategy == "ildpc":
            k = self.key_bits
            if not 1 <= self.syndrome_bits <= k:
                raise ConfigError(f"syndrome_bits must be in [1, {k}] (the key's data bits)")
            if self.layout.is_rotation().any() and self.angle_quantizer.bits != (k // 3):
                # a syndrome covers k bits: a rotation key of more bits would be protected
                # only in part (and decoded with the wrong quantiser)
                raise ConfigError(
                    f"the skeleton has a ROTATION key: ildpc needs angle_quantizer.bits = "
                    f"quantizer.bits ({k // 3}), got {self.angle_quantizer.bits}"
                )
            if self.has_mother and self.check_bits:
                raise ConfigError("check_bits apply to syndrome_code ldpc only (rc has none)")
            if self.has_mother and k > MAX_RC_BITS:
                raise ConfigError(f"syndrome_code rc takes keys of at most {MAX_RC_BITS} bits")
            if not 0 <= self.check_bits < self.syndrome_bits:
                raise ConfigError(
                    f"check_bits must be in [0, syndrome_bits={self.syndrome_bits}), "
                    f"got {self.check_bits}"
                )
        extra = FEC_HEAD.size if self.strategy == "fec" else 0  # a parity packet's head
        if self.max_packet_size < PACKET_OVERHEAD + extra + self.fragment_size:
            raise ConfigError(
                f"max_packet_size {self.max_packet_size} cannot hold one fragment "
                f"({PACKET_OVERHEAD + extra} + {self.fragment_size} bytes)"
            )
        if self.representation == "fk" and self.strategy in ("ildpc",):
            raise ConfigError("ildpc sends positions: use representation='positions'")
        if len(self.performer) > MAX_NAME_CHARS or not self.performer.isprintable():
            raise ConfigError(
                f"performer name: at most {MAX_NAME_CHARS} printable characters, "
                f"got {self.performer!r}"
            )
        if self.strategy == "fec":
            self.fec_layout  # noqa: B018 - checks the parity and the block's size

    # -- derived ------------------------------------------------------------------------------
    @cached_property
    def layout(self) -> KeyLayout:
        return KeyLayout.build(self.skeleton, self.representation)

    @property
    def n_keys(self) -> int:
        return self.layout.n_keys

    @property
    def key_bits(self) -> int:
        """``k``: data bits of one key (three values)."""
        return 3 * self.quantizer.bits

    @property
    def value_bytes(self) -> int:
        bits = self.quantizer.bits
        if self.layout.is_rotation().any():
            bits = max(bits, self.angle_quantizer.bits)
        return (3 * bits + 7) // 8

    @property
    def redundancy_bytes(self) -> int:
        """Bytes per fragment and offset: syndrome or copy."""
        if self.strategy == "ildpc":
            return (self.syndrome_bits + 7) // 8
        if self.strategy == "duplicate":
            return self.value_bytes
        return 0

    @cached_property
    def fragment_layout(self) -> FragmentLayout:
        return FragmentLayout(
            self.n_keys, self.value_bytes, len(self.offsets), self.redundancy_bytes
        )

    @property
    def fragment_size(self) -> int:
        return self.fragment_layout.size

    @property
    def keys_per_packet(self) -> int:
        # fec: a parity packet carries a data packet's payload and its own 4-byte head
        room = self.max_packet_size - (FEC_HEAD.size if self.strategy == "fec" else 0)
        return self.fragment_layout.per_packet(room)

    @property
    def packets_per_frame(self) -> int:
        return -(-self.n_keys // self.keys_per_packet)

    @property
    def bytes_per_frame(self) -> int:
        """Bytes on the wire per frame, headers included (config carousel excluded); ``fec``:
        its parity packets' share, rounded up."""
        data = self.n_keys * self.fragment_size + self.packets_per_frame * PACKET_OVERHEAD
        if self.strategy != "fec":
            return data
        lay = self.fec_layout
        return data + -(-lay.n_parity * lay.parity_packet_size // lay.window)

    @cached_property
    def fec_layout(self) -> FecLayout:
        """The ``fec`` strategy's share layout (:mod:`codec.stream.fec`)."""
        if self.strategy != "fec":
            raise ConfigError(f"strategy {self.strategy} sends no fec parity")
        return FecLayout.of(self)

    @property
    def key_time_modulus(self) -> int:
        return key_time_modulus(self.window)

    @property
    def lead(self) -> int:
        """Frames the data waits for the redundancy it carries (leading offsets)."""
        return max((0, *self.offsets))

    @property
    def trail(self) -> int:
        """Frames a frame's last redundancy comes after its data (trailing offsets)."""
        return -min((0, *self.offsets))

    @cached_property
    def schedule(self) -> Schedule:
        return Schedule(self.interleaver, self.window, self.lead, self.code_seed, self.trail)

    @property
    def latency_frames(self) -> int:
        """Capture-to-playout delay implied by the config, in frames (no network margin)."""
        return self.schedule.latency_frames

    @property
    def latency_s(self) -> float:
        return self.latency_frames / self.fps

    @property
    def has_mother(self) -> bool:
        """Whether the offsets' syndromes are row slices of one mother code (``ildpc`` with
        ``rc``), decoded jointly by ML."""
        return self.strategy == "ildpc" and self.syndrome_code == "rc"

    @cached_property
    def mother(self) -> RateCompatibleCode:
        """``rc``: the mother code whose row slices are the offsets' syndromes."""
        if not self.has_mother:
            raise ConfigError("only syndrome_code rc has a mother code")
        return RateCompatibleCode(
            self.key_bits, self.syndrome_bits, len(self.offsets), self.code_seed
        )

    @cached_property
    def codes(self) -> tuple[LdpcCode, ...] | tuple[SyndromeSlice, ...]:
        """Per offset, what computes its syndrome: an LDPC code (``ldpc``: different seeds,
        so two syndromes add up) or a slice of the mother code (``rc``)."""
        if self.strategy != "ildpc":
            return ()
        if self.has_mother:
            return self.mother.slices
        return tuple(
            LdpcCode(
                LdpcParams(
                    self.key_bits,
                    self.syndrome_bits,
                    self.column_weight,
                    self.code_seed + i,
                    self.check_bits,
                )
            )
            for i in range(len(self.offsets))
        )

    def replace(self, **changes: Any) -> StreamConfig:
        return dataclasses.replace(self, **changes)

    # -- wire form ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Skeleton):
                v = v.to_dict()
            elif isinstance(v, Quantizer):
                v = dataclasses.asdict(v)
            elif isinstance(v, tuple):
                v = list(v)
            d[f.name] = v
        if not self.performer:
            del d["performer"]  # optional on the wire: see the class docstring
        if not self.fec_parity:
            del d["fec_parity"]
        if self.syndrome_code == "ldpc":
            del d["syndrome_code"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StreamConfig:
        """Build from the wire form, which is checked completely first."""
        check_config_dict(d)
        kw = dict(d)
        kw["skeleton"] = Skeleton.from_dict(kw["skeleton"])
        kw["quantizer"] = Quantizer(**kw["quantizer"])
        kw["angle_quantizer"] = Quantizer(**kw["angle_quantizer"])
        kw["offsets"] = tuple(kw["offsets"])
        return cls(**kw)

    def to_bytes(self) -> bytes:
        """Versioned, compressed, CRC-protected serialisation (round-trips exactly)."""
        return ConfigBlob(json.dumps(self.to_dict(), sort_keys=True).encode()).pack()

    @classmethod
    def from_bytes(cls, data: bytes) -> StreamConfig:
        blob = ConfigBlob.parse(data)
        try:
            d = json.loads(blob.json)
            return cls.from_dict(d)
        except (ValueError, KeyError, TypeError, RecursionError, OverflowError) as err:
            raise FragmentError(f"config blob does not decode: {err}") from err

    @cached_property
    def config_hash(self) -> int:
        """32 bits of SHA-256 of the serialised config: identifies it on the wire."""
        return int.from_bytes(hashlib.sha256(self.to_bytes()).digest()[:4], "little")


# -- presets ------------------------------------------------------------------------------

# +-16.384 m in 0.5 mm steps: a large capture volume (or a 10 s walk from the origin) fits
FIXED16 = Quantizer("fixed", 16, -16.384, 16.384)
# a root ROTATION key's angles (degrees) in as many bits as a position, so its syndromes
# cover all of it: a full turn in 0.0055 degree steps (the error wraps at the turn)
ANGLE16 = Quantizer("fixed", 16, -180.0, 180.0)


def _presets() -> dict[str, dict[str, Any]]:
    return {
        # the paper's baselines: hierarchical FK keys as float32, no redundancy
        "simple": {
            "strategy": "simple",
            "representation": "fk",
            "interleaver": "none",
            "window": 1,
            "offsets": (),
        },
        "interleaved": {
            "strategy": "interleaved",
            "representation": "fk",
            "interleaver": "random",
            "window": 90,
            "offsets": (),
        },
        # the paper: positions as float32, D_I = 90, D_L = 15, syndrome bits = data bits
        "paper": {
            "strategy": "ildpc",
            "representation": "positions",
            "interleaver": "random",
            "window": 90,
            "offsets": (15,),
            "syndrome_bits": 96,
            "check_bits": 0,
        },
        # equal bytes to `paper`: the syndrome replaced by a plain copy of frame t + D_L
        "duplicate": {
            "strategy": "duplicate",
            "representation": "positions",
            "interleaver": "random",
            "window": 90,
            "offsets": (15,),
        },
        # ours, broadcast (<= 10 s added delay; README "Coding gain": measured on clips other
        # than the evaluation clips): 16-bit Gray positions (half the paper's value bytes),
        # three rate-compatible syndromes of m = 32 of k = 48 bits (the bytes of two copies)
        # trailing the data by 80, 130 and 181 frames, decoded jointly by ML (any two are
        # exact), a spread interleaver over 60 frames (2 x 60 + 181 - 1 = 300 frames, 10.0
        # s). Chosen on the tuning clips in the fourteenth session (README "A trailing
        # default"), by the geometric mean of its ratio to the better baseline at 74 %/35,
        # 50 %/10 and 30 %/5 (0.95 against 1.01 for the leading 12, 16, 21 over 140 it
        # replaced), among the schedules that leave no frame with its data and every slice
        # on ticks of one residue mod 2..8 (a periodic loss would take all of them: the two
        # that scored better, -90, -140, -191 over 55 and -90, -150, -201 over 50, fail mod
        # 2 and mod 3; tests/codec/test_presets.py).
        "default": {
            "strategy": "ildpc",
            "representation": "positions",
            "interleaver": "spread",
            "window": 60,
            "offsets": (-80, -130, -181),
            "syndrome_bits": 32,
            "check_bits": 0,
            "syndrome_code": "rc",
            "quantizer": FIXED16,
            "angle_quantizer": ANGLE16,
        },
        # `default`'s values and leading syndromes (its schedule until the fourteenth
        # session) at the paper's exact delay (2 x 70 + 55 - 1 = 194 frames = 6.47 s), to
        # separate what the coding buys from what the longer window buys
        "equal-delay": {
            "strategy": "ildpc",
            "representation": "positions",
            "interleaver": "spread",
            "window": 70,
            "offsets": (35, 55),
            "syndrome_bits": 48,
            "check_bits": 0,
            "quantizer": FIXED16,
            "angle_quantizer": ANGLE16,
        },
        # serial radios (115200 baud carries ~11 kB/s): one short syndrome, small fragments
        "radio": {
            "strategy": "ildpc",
            "representation": "positions",
            "interleaver": "spread",
            "window": 12,
            "offsets": (6,),
            "syndrome_bits": 16,
            "check_bits": 4,
            "quantizer": FIXED16,
            "angle_quantizer": ANGLE16,
        },
        # interactive: under 1 s of added delay (2 D_I + |D_L| - 1 = 29 frames at 30 fps);
        # three rate-compatible syndromes of 32 bits trailing the data by 8, 16 and 24
        # frames over a 3-frame spread interleaver (twelfth session, README "Trailing
        # redundancy": the data goes first, so a lone syndrome meets a two-sided estimate;
        # it beat 2, 5, 8 over 11 at every point on the tuning clips, in packets and in time)
        "interactive": {
            "strategy": "ildpc",
            "representation": "positions",
            "interleaver": "spread",
            "window": 3,
            "offsets": (-8, -16, -24),
            "syndrome_bits": 32,
            "check_bits": 0,
            "syndrome_code": "rc",
            "quantizer": FIXED16,
            "angle_quantizer": ANGLE16,
        },
        # live (games, VR): under 150 ms of added delay (no interleaving, 2 + 3 - 1 = 4
        # frames = 133 ms at 30 fps); three 32-bit syndromes at the next three frames; small
        # packets (256 bytes: a frame of 35 keys in 4), so one loss takes few keys
        "live": {
            "strategy": "ildpc",
            "representation": "positions",
            "interleaver": "none",
            "window": 1,
            "offsets": (1, 2, 3),
            "syndrome_bits": 32,
            "check_bits": 0,
            "syndrome_code": "rc",
            "quantizer": FIXED16,
            "angle_quantizer": ANGLE16,
            "max_packet_size": 256,
        },
    }


# -- baselines (issue 12): each syndrome class's preset against plain copies of the keys
# (`-copy`, the duplicate strategy at other offsets) and against packet-level erasure coding
# (`-fec`), on the same quantisers, at >= its bytes per frame and >= its delay, within its
# latency class. Offsets, window, interleaver (and the fec parity) come from a measured sweep
# (scripts/tune_baselines.py) on clips 003_01, 003_02, 03_03 and 135_06, never the evaluation
# clips 07_05, 131_04, 85_14-neo: see README "Baselines".
_BASELINES: dict[str, tuple[str, dict[str, Any]]] = {
    # trailing copies (twelfth session; before: leading copies at 12, 21 over 140 frames,
    # 11.20 / 1.04 / 0.70 mm on the tuning clips where these give 6.25 / 1.22 / 0.58)
    "default-copy": (
        "default",
        {"strategy": "duplicate", "interleaver": "spread", "window": 70, "offsets": (-80, -161)},
    ),
    "default-fec": (
        "default",
        {"strategy": "fec", "interleaver": "spread", "window": 150, "fec_parity": 133},
    ),
    # trailing copies (twelfth session; before: leading copies at 5, 10 over 10 frames, which
    # the trailing ones beat at every point on the tuning clips)
    "interactive-copy": (
        "interactive",
        {"strategy": "duplicate", "interleaver": "spread", "window": 4, "offsets": (-11, -22)},
    ),
    "interactive-fec": (
        "interactive",
        {"strategy": "fec", "interleaver": "spread", "window": 15, "fec_parity": 127},
    ),
    # trailing copies (twelfth session; before: leading at 1, 3, which the trailing ones beat
    # at 30 %/5 and matched at 10 % in 100 ms bursts on the tuning clips)
    "live-copy": (
        "live",
        {
            "strategy": "duplicate",
            "interleaver": "none",
            "window": 1,
            "offsets": (-1, -3),
            "max_packet_size": 256,
        },
    ),
    # blocks are whole frames: 2 frames (3 frames = 100 ms of delay) is the longest block
    # within the class, one frame short of `live`'s delay
    "live-fec": (
        "live",
        {
            "strategy": "fec",
            "interleaver": "none",
            "window": 2,
            "fec_parity": 101,
            "max_packet_size": 600,
        },
    ),
}


def _baselines(table: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out = {}
    for name, (of, fields) in _BASELINES.items():
        if of in table:
            same = ("representation", "quantizer", "angle_quantizer")
            out[name] = {**{k: table[of][k] for k in same if k in table[of]}, **fields}
    return out


def _all_presets() -> dict[str, dict[str, Any]]:
    table = _presets()
    return {**table, **_baselines(table)}


PRESETS = tuple(_all_presets())


# The presets' windows and offsets are frames at this rate. The latency classes and their
# baselines (TIMED_PRESETS) are budgets of time, so a stream at another rate gets the same
# times (preset_at): at 120 fps `default` interleaves over 558 frames, as 140 at 30 fps,
# where frames alone gave it 2.5 s of its 10 and let a 0.6 s burst through (README "Frame
# rates"). The paper's presets keep the paper's frames; `radio` is for links too slow for
# high rates.
TIMED_PRESETS = frozenset({"default", "equal-delay", "interactive", "live", *_BASELINES})


def _delay_frames(window: int, offsets: list[int]) -> int:
    """Schedule.latency_frames of a window and its offsets (rising in size; trailing ones
    negative): 2 D_I + |D_L| - 1."""
    return 2 * window + (abs(offsets[-1]) if offsets else 0) - 1


def preset_at(name: str, fps: float) -> dict[str, Any]:
    """Preset ``name``'s fields for a stream at ``fps``: a timed preset's window and offsets
    scaled from REFERENCE_FPS and rounded, the others as they are. The window is at most
    MAX_WINDOW, and none where it would hold fewer frames than there are offsets
    (`interactive` under 7 fps); the offsets are distinct, rising and within the window. A
    class preset has no more delay than at REFERENCE_FPS (Schedule.latency_frames' constant
    frames do not scale: a frame comes off the window, or off the last offset), and a
    baseline its class preset's delay (a fec window, which moves it two frames at a time,
    may stay a frame short, as at REFERENCE_FPS; past 120 fps `default-fec`'s window is at
    MAX_WINDOW while `default`'s lead still grows)."""
    table = _all_presets()
    if name not in table:
        raise ConfigError(f"unknown preset {name!r}; expected one of {', '.join(table)}")
    fields = dict(table[name])
    scale = fps / REFERENCE_FPS
    if name not in TIMED_PRESETS or not (math.isfinite(scale) and scale > 0) or scale == 1.0:
        return fields
    w_ref, off_ref = fields["window"], list(fields.get("offsets", ()))
    # trailing offsets (negative) scale as their sizes, which rise like leading ones
    sign = -1 if off_ref and off_ref[0] < 0 else 1
    off_ref = [abs(d) for d in off_ref]
    window = w_ref
    if window > 1:
        window = min(MAX_WINDOW, max(1, round(window * scale)))
        if window < len(off_ref) and sign > 0:  # (leading offsets must fit the window)
            window = 1
    offsets: list[int] = []
    for d in off_ref:
        d = max(1, round(d * scale), offsets[-1] + 1 if offsets else 1)
        if sign < 0:  # (no window bounds a trailing offset)
            offsets.append(min(d, MAX_TRAIL))
        else:
            offsets.append(min(d, window) if window > 1 else d)
    budget = min(_delay_frames(w_ref, off_ref) * scale, MAX_LATENCY_FRAMES)
    while _delay_frames(window, offsets) > budget:
        if window > (1 if sign < 0 else max(offsets[-1] if offsets else 1, 1)):
            window -= 1
        elif offsets and offsets[-1] > (offsets[-2] + 1 if len(offsets) > 1 else 1):
            offsets[-1] -= 1
        else:  # (live below 30 fps: three distinct offsets are three frames)
            break
    if name in _BASELINES:
        of = preset_at(_BASELINES[name][0], fps)
        want = _delay_frames(of["window"], list(of["offsets"]))
        while _delay_frames(window, offsets) < want:
            grow = sign < 0 and offsets[-1] < MAX_TRAIL if offsets else False
            if offsets and (grow or window == 1 or offsets[-1] < window):
                offsets[-1] += 1
            elif window < MAX_WINDOW and _delay_frames(window + 1, offsets) <= want:
                window += 1
            else:  # (a fec window a frame short, as at 30 fps; default-fec past 120 fps)
                break
    window, signed = _off_every_residue(fields, window, [sign * d for d in offsets])
    fields["window"], fields["offsets"] = window, tuple(signed)
    return fields


# A preset's schedule leaves no frame with its data and every slice on ticks of one residue
# mod 2..RESIDUE_PERIOD_MAX (Schedule.one_residue_share): scaled offsets that share a factor
# (all even at 60 and 120 fps) would give a periodic loss whole frames (fourteenth session,
# README "A trailing `default`"). NUDGE_MAX: how far preset_at moves an offset for it.
RESIDUE_PERIOD_MAX = 8
NUDGE_MAX = 5


def _on_one_residue(fields: dict[str, Any], window: int, offsets: list[int]) -> bool:
    return _residue_hit(fields["interleaver"], fields.get("code_seed", 1), window, tuple(offsets))


@functools.lru_cache(maxsize=1024)
def _residue_hit(kind: str, seed: int, window: int, offsets: tuple[int, ...]) -> bool:
    """Whether some frame of this schedule has its data and every slice on one residue mod
    2..RESIDUE_PERIOD_MAX (cached: preset_at runs for every config a preset builds)."""
    lead = max([d for d in offsets if d > 0], default=0)
    trail = max([-d for d in offsets if d < 0], default=0)
    sched = Schedule(kind, window, lead, seed, trail)
    return any(sched.one_residue_share(offsets, p) > 0 for p in range(2, RESIDUE_PERIOD_MAX + 1))


def _off_every_residue(
    fields: dict[str, Any], window: int, offsets: list[int]
) -> tuple[int, list[int]]:
    """``window`` and ``offsets`` scaled to another rate, or the nearest schedule of the same
    delay that leaves no frame on one residue: every offset moved by at most NUDGE_MAX
    frames (rising; leading ones within the window), the window by at most NUDGE_MAX // 2
    and the largest offset the other way by twice that, which keeps 2 D_I + |D_L| - 1. As
    they are where none does."""
    if not offsets or not _on_one_residue(fields, window, offsets):
        return window, offsets
    sign = -1 if offsets[0] < 0 else 1
    size = [abs(d) for d in offsets]
    w_moves = [0] if window == 1 else range(-(NUDGE_MAX // 2), NUDGE_MAX // 2 + 1)
    cands = []
    for dw in w_moves:
        for move in itertools.product(range(-NUDGE_MAX, NUDGE_MAX + 1), repeat=len(size) - 1):
            cost = sum(map(abs, move)) + (NUDGE_MAX + 1) * abs(dw)  # (offsets first)
            cands.append((cost, dw, move))
    cands.sort()
    for _, dw, move in cands[1:]:
        w = window + dw
        cand = [d + m for d, m in zip(size[:-1], move, strict=True)] + [size[-1] - 2 * dw]
        rising = all(a < b for a, b in itertools.pairwise(cand))
        if w < 1 or w > MAX_WINDOW or cand[0] < 1 or not rising:
            continue
        if (sign > 0 and w > 1 and cand[-1] > w) or (sign < 0 and cand[-1] > MAX_TRAIL):
            continue
        signed = [sign * d for d in cand]
        if not _on_one_residue(fields, w, signed):
            return w, signed
    return window, offsets


def _fec_window_that_fits(skeleton: Skeleton, kw: dict[str, Any]) -> int:
    """The longest window up to ``kw["window"]`` whose fec block keeps fec.MAX_BLOCK_SHARES (a
    window scaled up for a high frame rate can outgrow it on a big rig or small packets)."""
    one = StreamConfig(skeleton=skeleton, **{**kw, "window": 1}).fec_layout
    w = int(kw["window"])
    while w > 1:
        try:
            dataclasses.replace(one, window=w)  # (FecLayout checks the block's shares)
            break
        except ConfigError:
            w -= 1
    return w


def preset(name: str, skeleton: Skeleton, **overrides: Any) -> StreamConfig:
    """A named preset on ``skeleton``; keyword overrides replace fields. A timed preset
    (TIMED_PRESETS) at an ``fps`` other than REFERENCE_FPS keeps its times (preset_at),
    unless ``window`` or ``offsets`` is given: those are frames, and the other is then the
    table's. A scaled fec window is shortened to keep the block within MAX_BLOCK_SHARES."""
    fps = overrides.get("fps", StreamConfig.__dataclass_fields__["fps"].default)
    rate = float(fps) if isinstance(fps, numbers.Real) and not isinstance(fps, bool) else 0.0
    frames_given = bool({"window", "offsets"} & overrides.keys())
    fields = preset_at(name, REFERENCE_FPS if frames_given else rate)
    kw = {**fields, **overrides}
    scaled = name in TIMED_PRESETS and not frames_given and rate != REFERENCE_FPS
    if scaled and kw.get("strategy") == "fec" and kw.get("fec_parity"):
        kw["window"] = _fec_window_that_fits(skeleton, kw)
    return StreamConfig(skeleton=skeleton, name=name, **kw)
