"""Stream configs as TOML files: write a preset out, read a custom one back, checked.

A file holds every field of :class:`~codec.stream.StreamConfig` but the skeleton, which
comes from the motion source (the receiver learns all of it from the carousel, as ever)::

    preset = "default"      # optional: the fields not given come from this preset
    strategy = "ildpc"
    window = 120
    offsets = [20, 60]
    ...
    [quantizer]
    kind = "fixed"
    bits = 16
    lo = -16.384
    hi = 16.384

The file is read whole but bounded (a regular file of at most ``MAX_CONFIG_FILE_BYTES``),
parsed with ``tomllib`` (``tomli`` on Python 3.10), and checked field by field with the same
checks a config from the link meets (:func:`codec.stream.schema.check_config_dict`), then
built on a stand-in skeleton so that the checks between fields run too; every error is one
line naming the file and, where the field is written, its line.
"""

from __future__ import annotations

import dataclasses
import os
import re
import stat
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from codec.errors import ConfigError
from codec.quantize import Quantizer
from codec.skeleton import Skeleton
from codec.stream import PRESETS, StreamConfig
from codec.stream.config import REFERENCE_FPS, preset
from codec.stream.schema import MAX_FPS, MIN_FPS, check_config_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - the 3.10 install pulls tomli (pyproject.toml)
    import tomli as tomllib

#: a full config file is ~0.5 kB; 64 KiB bounds what a wrong path (a log, a device) costs
MAX_CONFIG_FILE_BYTES = 64 << 10

# a root with three children spanning space (so positions fix its orientation and no
# ROTATION key is needed, as on most capture rigs): enough for every check that needs a
# skeleton; the real one may still refuse a config (its packet size, its keys), named then
_ROT = ["Zrotation", "Xrotation", "Yrotation"]
_STAND_IN = Skeleton.from_dict(
    {
        "names": ["root", "a", "b", "c"],
        "parents": [-1, 0, 0, 0],
        "offsets": [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]],
        "channels": [["Xposition", "Yposition", "Zposition", *_ROT], _ROT, _ROT, _ROT],
    }
)


@dataclass(frozen=True)
class ConfigFile:
    """A checked config file: the StreamConfig fields it sets (skeleton aside)."""

    path: str
    fields: dict[str, Any]

    def build(self, skeleton: Skeleton, **overrides: Any) -> StreamConfig:
        """The config on ``skeleton``; errors name the file."""
        try:
            return StreamConfig(skeleton=skeleton, **{**self.fields, **overrides})
        except ConfigError as e:
            raise ConfigError(f"{self.path}: {e}") from None

    @property
    def label(self) -> str:
        """What reports call it: the file's name without ``.toml``."""
        return Path(self.path).stem


def preset_fields(name: str, fps: float = REFERENCE_FPS) -> dict[str, Any]:
    """Every field of preset ``name`` at ``fps`` but the skeleton, as StreamConfig keywords
    (a timed preset's window and offsets keep their times: codec.stream.preset_at)."""
    cfg = preset(name, _STAND_IN, fps=fps)
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != "skeleton"}


# -- writing ------------------------------------------------------------------------------
def to_toml(fields: dict[str, Any], comment: str = "") -> str:
    """A config's fields as a TOML document (plain values first, then the quantiser tables)."""
    lines = [f"# {c}" for c in comment.splitlines()]
    tables = []
    for k, v in fields.items():
        if isinstance(v, Quantizer):
            tables.append((k, dataclasses.asdict(v)))
        else:
            lines.append(f"{k} = {_value(v)}")
    for k, d in tables:
        lines += ["", f"[{k}]", *(f"{kk} = {_value(vv)}" for kk, vv in d.items())]
    return "\n".join(lines) + "\n"


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # '16.384', '1e-05', 'inf': all TOML floats
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write a {type(v).__name__} to TOML")


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


# -- reading ------------------------------------------------------------------------------
def read_text(path: str | Path) -> str:
    """A regular file of at most MAX_CONFIG_FILE_BYTES, as UTF-8 (non-blocking open: a FIFO
    or a device is refused before any read)."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise ConfigError(f"{p}: cannot read config file ({e.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{p}: not a regular file; expected a TOML config file")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(MAX_CONFIG_FILE_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"{p}: cannot read config file ({e.strerror})") from None
    finally:
        os.close(fd)
    if len(data) > MAX_CONFIG_FILE_BYTES:
        raise ConfigError(f"{p}: config file larger than {MAX_CONFIG_FILE_BYTES:,} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise ConfigError(f"{p}:{line}: config file is not UTF-8 text") from None


def load(path: str | Path) -> ConfigFile:
    """Read and check a TOML config file."""
    return parse(read_text(path), str(path))


def parse(text: str, where: str = "<config>") -> ConfigFile:
    """Check a TOML config document; ``where`` names it in errors."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not valid TOML: {e}") from None
    base_name = doc.pop("preset", None)
    if base_name is not None and (not isinstance(base_name, str) or base_name not in PRESETS):
        raise ConfigError(
            f"{where}:{_line(text, 'preset')}: preset must be one of {', '.join(PRESETS)}, "
            f"got {base_name!r}"
        )
    # a file that starts from a preset at another rate gets the preset at that rate, as
    # codec.stream.preset gives it (its window and offsets in frames where the file sets
    # either); a bad fps is left to the checks below, which name its line
    fps = doc.get("fps", REFERENCE_FPS)
    ok_fps = isinstance(fps, (int, float)) and not isinstance(fps, bool)
    ok_fps = ok_fps and MIN_FPS <= fps <= MAX_FPS and not {"window", "offsets"} & doc.keys()
    try:
        rate = float(fps) if ok_fps else REFERENCE_FPS
        base = preset_fields(base_name, rate) if base_name else _defaults()
    except ConfigError as e:
        raise ConfigError(f"{where}:{_line(text, 'preset')}: preset {base_name}: {e}") from None
    known = set(base)
    for k in doc:
        if k not in known:
            raise ConfigError(
                f"{where}:{_line(text, k)}: unknown field {k!r}; expected one of "
                f"{', '.join(sorted(known | {'preset'}))}"
            )
    # the wire form of base + file, checked like a config from the link
    wire = StreamConfig(skeleton=_STAND_IN, **base).to_dict()
    for k, v in doc.items():
        if isinstance(base[k], Quantizer):
            if not isinstance(v, dict):
                raise ConfigError(f"{where}:{_line(text, k)}: {k} must be a table [{k}]")
            extra = sorted(set(v) - set(wire[k]))
            if extra:
                raise ConfigError(
                    f"{where}:{_line(text, extra[0], k)}: unknown field {k}.{extra[0]}; "
                    "expected kind, bits, lo, hi"
                )
            wire[k] = {**wire[k], **v}
        else:
            wire[k] = v
    # fields the wire form leaves out at their default (performer, fec_parity) stay out
    always = set(StreamConfig(skeleton=_STAND_IN).to_dict())
    for f in dataclasses.fields(StreamConfig):
        v = wire.get(f.name)
        # (of the default's type only: `false` or 0.0 for an int is the schema's type error)
        if f.name not in always and type(v) is type(f.default) and v == f.default:
            del wire[f.name]
    try:
        check_config_dict(wire)
        fields = dict(base)
        for k in doc:
            if isinstance(base[k], Quantizer):
                fields[k] = Quantizer(**wire[k])
            elif isinstance(base[k], tuple):
                fields[k] = tuple(wire[k])
            elif isinstance(base[k], float):
                fields[k] = float(wire[k])
            else:  # (a field the wire form left out is at its default: the file set it so)
                fields[k] = wire[k] if k in wire else _FIELD_DEFAULTS[k]
        # the checks between fields (check_bits < syndrome_bits, ...), on a stand-in
        StreamConfig(skeleton=_STAND_IN, **fields)
    except ConfigError as e:
        raise ConfigError(f"{where}{_where_in(text, str(e))}: {e}") from None
    return ConfigFile(where, fields)


#: what a field the wire form leaves out at its default (performer, fec_parity,
#: syndrome_code) is
_FIELD_DEFAULTS = {f.name: f.default for f in dataclasses.fields(StreamConfig)}


def _where_in(text: str, message: str) -> str:
    """``:LINE`` of the field an error message starts with, if the file sets it."""
    m = re.match(r"([a-z_]+)(?:\.([a-z_]+)|\[\d+\])?:", message)
    line = None
    if m and m.group(2):
        line = _line(text, m.group(2), m.group(1))
    elif m:
        line = _line(text, m.group(1))
    if line is None:  # the first field the message names that the file sets
        for name in re.findall(r"[a-z_]+", message):
            if name in _FIELD_NAMES and (line := _line(text, name)):
                break
    return f":{line}" if line else ""


_FIELD_NAMES = sorted(
    (f.name for f in dataclasses.fields(StreamConfig) if f.name != "skeleton"), key=len
)[::-1]


def _defaults() -> dict[str, Any]:
    cfg = StreamConfig(skeleton=_STAND_IN)
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != "skeleton"}


def _line(text: str, key: str, table: str | None = None) -> int | None:
    """The line where ``key`` is set (inside ``[table]`` if given), or None."""
    section: str | None = None
    pat = re.compile(rf"^\s*{re.escape(key)}\s*=")
    for n, line in enumerate(text.splitlines(), start=1):
        m = re.match(r"^\s*\[([^\]]+)\]", line)
        if m:
            section = m.group(1).strip()
            continue
        if pat.match(line) and section == table:
            return n
    return None
