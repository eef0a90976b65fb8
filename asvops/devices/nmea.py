"""NMEA 0183 framing and parsing, pure: feed bytes, get sentences."""

from __future__ import annotations


def checksum(body: str | bytes) -> str:
    """The NMEA checksum of ``body`` (the characters between ``$``/``!`` and ``*``): XOR of the bytes, two
    upper-case hex digits."""
    data = body.encode("ascii") if isinstance(body, str) else body
    x = 0
    for b in data:
        x ^= b
    return f"{x:02X}"


def frame(body: str) -> bytes:
    """A complete sentence on the wire: ``$`` + body + ``*HH`` + CR LF."""
    return f"${body}*{checksum(body)}\r\n".encode("ascii")
