"""A config from the link is checked completely before anything is built from it: every
single-field mutation of a real config is refused with a ConfigError naming the field, and
a receiver fed it as valid CONFIG packets (right CRCs, right hash) counts it as malformed and
carries on."""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Callable
from typing import Any

import pytest

from codec.errors import ConfigError, FragmentError
from codec.stream import StreamConfig, StreamEncoder, StreamReceiver, preset
from codec.stream.schema import MAX_JOINTS, MAX_WINDOW, check_config_dict
from codec.wire import ConfigBlob, ConfigSegment, Packet, PacketHeader, PacketType
from sim.synth import builtin_motion, builtin_skeleton

CFG = preset("default", builtin_skeleton())
BASE = CFG.to_dict()


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def apply(d: dict[str, Any]) -> None:
        *head, last = path.split(".")
        for p in head:
            d = d[p]
        d[last] = value

    return apply


def _nested(depth: int) -> Any:
    v: Any = 0
    for _ in range(depth):
        v = [v]
    return v


MUTATIONS: dict[str, Callable[[dict[str, Any]], None]] = {
    "code_seed negative": _set("code_seed", -1),
    "syndrome_bits as float": _set("syndrome_bits", 48.0),
    "window as bool": _set("window", True),
    "window huge": _set("window", 10**7),
    "window 10**400": _set("window", 10**400),
    "fps infinite": _set("fps", float("inf")),
    "fps zero": _set("fps", 0),
    "fps as string": _set("fps", "30"),
    "offsets not a list": _set("offsets", 20),
    "nine offsets": _set("offsets", list(range(1, 10))),
    "syndrome_code unknown": _set("syndrome_code", "turbo"),
    "syndrome_code as int": _set("syndrome_code", 1),
    "syndrome_code empty": _set("syndrome_code", ""),
    "offset as float": _set("offsets", [20.5, 60]),
    "column weight 96": _set("column_weight", 96),
    "check bits = syndrome bits": _set("check_bits", BASE["syndrome_bits"]),
    "max packet size 10**9": _set("max_packet_size", 10**9),
    "quantizer missing": lambda d: d.pop("quantizer"),
    "unknown field": _set("extra", 1),
    "quantizer bits 1000": _set("quantizer.bits", 1000),
    "quantizer lo nan": _set("quantizer.lo", float("nan")),
    "skeleton not an object": _set("skeleton", [1, 2]),
    "parents 1e400": _set("skeleton.parents", [float("inf")] * len(BASE["skeleton"]["names"])),
    "parent after child": _set("skeleton.parents", [-1] + [5] * 30),
    "names not strings": _set("skeleton.names", list(range(len(BASE["skeleton"]["names"])))),
    "offsets of 2": _set("skeleton.offsets", [[0.0, 0.0]] * len(BASE["skeleton"]["names"])),
    "offset nan": _set("skeleton.offsets", [[float("nan")] * 3] * len(BASE["skeleton"]["names"])),
    "unknown channel": _set("skeleton.channels", [["Wrotation"]] * len(BASE["skeleton"]["names"])),
    "deep nesting": _set("name", _nested(50)),
    "duplicate joint names": _set("skeleton.names", ["j"] * len(BASE["skeleton"]["names"])),
    "40,000 joints": _set(
        "skeleton",
        {
            "names": [f"j{i}" for i in range(40_000)],
            "parents": [-1] + list(range(39_999)),
            "offsets": [[0.0, 0.1, 0.0]] * 40_000,
            "channels": [["Xrotation"]] * 40_000,
        },
    ),
}


def _mutated(name: str) -> dict[str, Any]:
    d = copy.deepcopy(BASE)
    MUTATIONS[name](d)
    return d


def test_the_real_config_passes() -> None:
    check_config_dict(json.loads(json.dumps(BASE)))
    assert StreamConfig.from_dict(json.loads(json.dumps(BASE))).config_hash == CFG.config_hash


@pytest.mark.parametrize("name", MUTATIONS)
def test_every_mutation_is_a_config_error(name: str) -> None:
    d = json.loads(json.dumps(_mutated(name)))  # what the wire would carry
    with pytest.raises(ConfigError):
        check_config_dict(d)
    with pytest.raises(ConfigError):
        StreamConfig.from_dict(d)


def test_messages_name_the_field() -> None:
    with pytest.raises(ConfigError, match="code_seed"):
        check_config_dict(_mutated("code_seed negative"))
    with pytest.raises(ConfigError, match="syndrome_bits: expected int, got float"):
        check_config_dict(_mutated("syndrome_bits as float"))
    with pytest.raises(ConfigError, match=rf"window: must be in \[1, {MAX_WINDOW}\]"):
        check_config_dict(_mutated("window huge"))
    with pytest.raises(ConfigError, match=f"1 to {MAX_JOINTS} joints, got 40000"):
        check_config_dict(_mutated("40,000 joints"))
    with pytest.raises(ConfigError, match=r"skeleton.offsets\[0\]\[0\]"):
        check_config_dict(_mutated("offset nan"))


def _config_packets(d: dict[str, Any], session: int) -> list[bytes]:
    blob = ConfigBlob(json.dumps(d, sort_keys=True).encode()).pack()
    h = int.from_bytes(hashlib.sha256(blob).digest()[:4], "little")
    return [
        Packet(PacketHeader(PacketType.CONFIG, session, i, 0, s.index), s.pack()).pack()
        for i, s in enumerate(ConfigSegment.split(blob, h, 1200))
    ]


def test_deep_json_is_refused_as_a_blob() -> None:
    blob = ConfigBlob(b"[" * 100_000 + b"]" * 100_000).pack()
    with pytest.raises(FragmentError):
        StreamConfig.from_bytes(blob)


def test_a_receiver_shrugs_off_every_mutation_and_keeps_its_session() -> None:
    motion = builtin_motion("walk", 30.0, 6.0)
    cfg = preset("interactive", motion.skeleton)
    keys = cfg.layout.keys_from_motion(motion)
    enc = StreamEncoder(cfg, session_id=7)
    rx = StreamReceiver(margin_s=0.0)
    n_bad = 0
    frames = 0
    for t in range(motion.n_frames):
        now = t / 30
        for p in (enc.config_packets() if t % 15 == 0 else []) + enc.push(keys[t]):
            rx.handle(p, now)
        if t % 5 == 0 and t // 5 < len(MUTATIONS):  # a hostile config every 5 frames
            name = list(MUTATIONS)[t // 5]
            for p in _config_packets(_mutated(name), session=1000 + t):
                rx.handle(p, now)
            n_bad += 1
        frames += len(rx.poll(now))
    st = rx.stats()
    assert n_bad == len(MUTATIONS)
    assert st.packets_malformed == n_bad  # each hostile config counted once, when complete
    assert st.sessions == 1 and rx.take is not None and rx.take.session == 7
    assert frames > 100
