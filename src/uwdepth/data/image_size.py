"""An image's size from its header, read before decoding: a few hundred bytes of a PNG or a
TIFF can declare a frame that decodes to gigabytes, so readers check the pixel count first.

Handles PNG, JPEG and classic TIFF (the formats the readers accept); anything else returns None
and is left to the decoder, which has its own, larger limit.
"""

from __future__ import annotations

import struct
from pathlib import Path

HEADER_BYTES = 1 << 16  # JPEG's frame header follows its metadata segments, usually within a few KB
_JPEG_FRAME_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) declared by the file's header, or None when it cannot be told."""
    with open(path, "rb") as handle:
        head = handle.read(HEADER_BYTES)
    if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    if head.startswith(b"\xff\xd8"):
        return _jpeg_size(head)
    if head[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff_size(path, "<" if head[:2] == b"II" else ">")
    return None


def _jpeg_size(head: bytes) -> tuple[int, int] | None:
    at = 2
    while at + 9 <= len(head):
        if head[at] != 0xFF:
            return None
        marker = head[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            at += 2
            continue
        (length,) = struct.unpack(">H", head[at + 2:at + 4])
        if marker in _JPEG_FRAME_MARKERS:
            height, width = struct.unpack(">HH", head[at + 5:at + 9])
            return width, height
        at += 2 + length
    return None


def _tiff_size(path: str | Path, order: str) -> tuple[int, int] | None:
    """Width and height tags (256, 257) of a classic TIFF's first directory."""
    with open(path, "rb") as handle:
        handle.seek(4)
        (offset,) = struct.unpack(order + "I", handle.read(4))
        handle.seek(offset)
        count_bytes = handle.read(2)
        if len(count_bytes) < 2:
            return None
        (count,) = struct.unpack(order + "H", count_bytes)
        entries = handle.read(12 * min(count, 4096))
    size = {}
    for k in range(len(entries) // 12):
        tag, kind, _, value = struct.unpack(order + "HHI4s", entries[12 * k:12 * k + 12])
        if tag in (256, 257):
            size[tag] = struct.unpack(order + ("H" if kind == 3 else "I"), value[:2] if kind == 3 else value)[0]
    return (size[256], size[257]) if len(size) == 2 else None
