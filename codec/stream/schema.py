"""The limits a stream config must keep, and the complete check of its wire form.

A config arrives from the link, so anybody on it can send one. :func:`check_config_dict`
checks every field's type, range and size, and the nesting, before anything is built from
it; every check is linear in the config's size. The limits also bound what a config can make
the receiver spend (memory for its rings, time per frame); the reason for each is beside it.
:class:`~codec.stream.config.StreamConfig` enforces the same ranges on configs built locally.
"""

from __future__ import annotations

import math
from typing import Any

from ..errors import ConfigError
from ..wire import MAX_REDUNDANCY_OFFSETS, PACKET_OVERHEAD
from .fec import MAX_PARITY_PERCENT

# Joints of a skeleton: production rigs with hands and a face have 150-300; a key per
# joint is at most MAX_KEYS (256, one byte on the wire) and End Sites on their parent cost
# no key, so 512 joints leave room while keeping per-joint work small.
MAX_JOINTS = 512
MAX_NAME_CHARS = 64  # joint and preset names (BVH and FBX names are far shorter)
# Frame rates: capture systems stream at 60 to 240 fps; at 240 fps the largest skeleton's
# fixed cost per frame (parse, interpolation, IK of 255 keys: ~1 ms here) still leaves most
# of the 4.2 ms deadline (at 480 fps its p99 was past the 2.1 ms deadline).
MIN_FPS, MAX_FPS = 1.0, 240.0
# Interleaving window D_I in frames: the broadcast class allows <= 10 s of added delay,
# i.e. 2 D_I + D_L <= 10 s; 600 frames is 5 s at 120 fps. The decoder's rings grow with it.
MAX_WINDOW = 600
# Trailing offsets (D_L < 0: a frame carries the redundancy of frames |D_L| before it) add
# |D_L| to the delay as a window does 2 D_I. Each is at most MAX_TRAIL, and a config's delay
# at most MAX_LATENCY_FRAMES, the most leading offsets can give (D_L <= D_I <= MAX_WINDOW), so
# the receiver's rings stay within the bounds they had (decoder.RING_MOST).
MAX_TRAIL = 2 * MAX_WINDOW
MAX_LATENCY_FRAMES = 3 * MAX_WINDOW - 1
# Ones per column of the sparse parity matrix: short regular LDPC codes use 3 or 4; the cost
# per block grows steeply past that (k = m = 96: 9 us at 3, 32 us at 4, 79 us at 8), and
# the decoder's per-frame budget (codec.stream.decoder.recover_budget) models up to 4.
MAX_COLUMN_WEIGHT = 4
# Syndrome codes of the ildpc strategy (codec.stream.config.StreamConfig.syndrome_code).
SYNDROME_CODES = ("ldpc", "rc")
# Seeds are numpy SeedSequence entropy: non-negative, and 32 bits is plenty.
MAX_SEED = 2**32 - 1
# Packets: at least a header, a CRC and one small fragment; at most a UDP datagram.
MIN_PACKET_SIZE, MAX_PACKET_SIZE = PACKET_OVERHEAD + 4, 65_507
# Quantiser ranges in the values' unit (metres, degrees): a capture volume is tens of metres.
MAX_RANGE = 1e6
MAX_OFFSET_M = 100.0  # a bone longer than 100 m is no skeleton
# Nesting of the wire JSON: config -> skeleton -> offsets -> [x, y, z] is 4 levels.
MAX_DEPTH = 4

_TOP: dict[str, type] = {
    "skeleton": dict,
    "fps": float,
    "strategy": str,
    "representation": str,
    "interleaver": str,
    "window": int,
    "offsets": list,
    "syndrome_bits": int,
    "check_bits": int,
    "quantizer": dict,
    "angle_quantizer": dict,
    "code_seed": int,
    "column_weight": int,
    "max_packet_size": int,
    "name": str,
}
# optional: a stream without a performer name, with no fec parity or with the ldpc syndrome
# code leaves the field out
# (see StreamConfig)
_OPTIONAL: dict[str, type] = {"performer": str, "fec_parity": int, "syndrome_code": str}
_SKELETON: dict[str, type] = {"names": list, "parents": list, "offsets": list, "channels": list}
_QUANTIZER: dict[str, type] = {"kind": str, "bits": int, "lo": float, "hi": float}
_CHANNELS = frozenset(f"{axis}{kind}" for axis in "XYZ" for kind in ("position", "rotation"))


def check_config_dict(d: Any) -> None:
    """Raise :class:`ConfigError` naming the first field that is not what a config holds."""
    given = {k: t for k, t in _OPTIONAL.items() if isinstance(d, dict) and k in d}
    _fields("config", d, {**_TOP, **given})
    _depth(d, 0)
    _range("fps", d["fps"], MIN_FPS, MAX_FPS)
    if "syndrome_code" in d and d["syndrome_code"] not in SYNDROME_CODES:
        raise ConfigError(
            f"syndrome_code: expected one of {', '.join(SYNDROME_CODES)}, "
            f"got {d['syndrome_code']!r}"[:160]
        )
    for name in ("strategy", "representation", "interleaver", "name"):
        _chars(name, d[name])
    if "performer" in d:
        _chars("performer", d["performer"])
        if not d["performer"].isprintable():
            raise ConfigError("performer: printable characters only")
    _range("window", d["window"], 1, MAX_WINDOW)
    if "fec_parity" in d:
        _range("fec_parity", d["fec_parity"], 1, MAX_PARITY_PERCENT)
    offsets = d["offsets"]
    if len(offsets) > MAX_REDUNDANCY_OFFSETS:
        raise ConfigError(f"config: at most {MAX_REDUNDANCY_OFFSETS} offsets, got {len(offsets)}")
    for i, o in enumerate(offsets):
        _typed(f"offsets[{i}]", o, int)
        if o < 0:  # trailing (StreamConfig checks that the signs agree)
            _range(f"offsets[{i}]", o, -MAX_TRAIL, -1)
        else:
            _range(f"offsets[{i}]", o, 1, MAX_WINDOW)
    _range("syndrome_bits", d["syndrome_bits"], 0, 96)
    _range("check_bits", d["check_bits"], 0, 96)
    if d["strategy"] == "ildpc" and d["check_bits"] >= max(d["syndrome_bits"], 1):
        raise ConfigError("config: check_bits must be less than syndrome_bits")
    _range("code_seed", d["code_seed"], 0, MAX_SEED)
    _range("column_weight", d["column_weight"], 1, MAX_COLUMN_WEIGHT)
    _range("max_packet_size", d["max_packet_size"], MIN_PACKET_SIZE, MAX_PACKET_SIZE)
    for q in ("quantizer", "angle_quantizer"):
        _fields(q, d[q], _QUANTIZER)
        _chars(f"{q}.kind", d[q]["kind"])
        _range(f"{q}.bits", d[q]["bits"], 2, 32)
        _range(f"{q}.lo", d[q]["lo"], -MAX_RANGE, MAX_RANGE)
        _range(f"{q}.hi", d[q]["hi"], -MAX_RANGE, MAX_RANGE)
    _check_skeleton(d["skeleton"])


def _check_skeleton(sk: Any) -> None:
    _fields("skeleton", sk, _SKELETON)
    names, parents, offsets, channels = sk["names"], sk["parents"], sk["offsets"], sk["channels"]
    j = len(names)
    if not 1 <= j <= MAX_JOINTS:
        raise ConfigError(f"skeleton: 1 to {MAX_JOINTS} joints, got {j}")
    if not len(parents) == len(offsets) == len(channels) == j:
        raise ConfigError("skeleton: names, parents, offsets and channels disagree in length")
    for i in range(j):
        _chars(f"skeleton.names[{i}]", _typed(f"skeleton.names[{i}]", names[i], str))
        p = _typed(f"skeleton.parents[{i}]", parents[i], int)
        if (i == 0 and p != -1) or (i > 0 and not 0 <= p < i):
            raise ConfigError(f"skeleton.parents[{i}]: must be -1 for the root, else < {i}")
        off = _typed(f"skeleton.offsets[{i}]", offsets[i], list)
        if len(off) != 3:
            raise ConfigError(f"skeleton.offsets[{i}]: expected 3 numbers, got {len(off)}")
        for a, v in enumerate(off):
            _range(f"skeleton.offsets[{i}][{a}]", v, -MAX_OFFSET_M, MAX_OFFSET_M)
        ch = _typed(f"skeleton.channels[{i}]", channels[i], list)
        if len(ch) > 6 or any(not isinstance(c, str) or c not in _CHANNELS for c in ch):
            raise ConfigError(f"skeleton.channels[{i}]: at most 6 BVH channel names")
    if len(set(names)) != j:
        raise ConfigError("skeleton: joint names must be unique")


def _fields(where: str, d: Any, spec: dict[str, type]) -> None:
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected an object, got {type(d).__name__}")
    if set(d) != set(spec):
        missing, extra = sorted(set(spec) - set(d)), sorted(set(d) - set(spec))
        raise ConfigError(f"{where}: missing fields {missing}, unknown fields {extra}")
    for name, kind in spec.items():
        _typed(f"{where}.{name}" if where != "config" else name, d[name], kind)


def _typed(where: str, v: Any, kind: type) -> Any:
    # JSON has one number type: an int is a fine float, but a float is no int, and a bool
    # is neither (Python's bool is an int)
    ok = (
        isinstance(v, (int, float)) and not isinstance(v, bool)
        if kind is float
        else isinstance(v, kind) and not isinstance(v, bool)
    )
    if not ok:
        raise ConfigError(f"{where}: expected {kind.__name__}, got {type(v).__name__}")
    return v


def _range(where: str, v: float, lo: float, hi: float) -> None:
    # an int compares exactly however large (JSON allows 10**400); a float must be finite
    if (isinstance(v, float) and not math.isfinite(v)) or not lo <= v <= hi:
        raise ConfigError(f"{where}: must be in [{lo:g}, {hi:g}], got {v!r}")


def _chars(where: str, s: str) -> None:
    if not 0 < len(s) <= MAX_NAME_CHARS:
        raise ConfigError(f"{where}: 1 to {MAX_NAME_CHARS} characters, got {len(s)}")


def _depth(v: Any, level: int) -> None:
    """Nesting at most MAX_DEPTH (the walk stops one level past it, so it is linear in the
    config's size and its recursion is bounded)."""
    if level > MAX_DEPTH:
        raise ConfigError(f"config: nested deeper than {MAX_DEPTH} levels")
    if isinstance(v, dict):
        for x in v.values():
            _depth(x, level + 1)
    elif isinstance(v, list):
        for x in v:
            _depth(x, level + 1)
