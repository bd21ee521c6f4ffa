"""Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999).

The encoded form holds no zero byte, so ``0x00`` delimits frames on a byte stream and a
receiver resynchronises by skipping to the next delimiter. Overhead is one byte per 254.
"""

from __future__ import annotations


class CobsError(ValueError):
    """The bytes are not a valid COBS encoding."""


def encode(data: bytes) -> bytes:
    out = bytearray()
    for part in data.split(b"\x00"):
        # each part is followed by an implicit zero (but the last); runs of 254 take code 255
        while len(part) >= 254:
            out.append(255)
            out += part[:254]
            part = part[254:]
        out.append(len(part) + 1)
        out += part
    return bytes(out)


def decode(data: bytes) -> bytes:
    out = bytearray()
    i = 0
    n = len(data)
    if n == 0:
        raise CobsError("empty frame")
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError("zero byte inside a frame")
        end = i + code
        if end > n:
            raise CobsError("frame truncated")
        block = data[i + 1 : end]
        if 0 in block:
            raise CobsError("zero byte inside a frame")
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)
