"""An image's size and samples from its own header, read before decoding: a few hundred bytes of a PNG
or a TIFF can declare a frame that decodes to gigabytes, so readers check what it decodes to first.

The format is told by the file's first bytes, as OpenCV tells it when decoding, never by its name:
PNG, JPEG, TIFF and BigTIFF, BMP, the PNM family with PAM and PFM, and WebP. Anything else, or a
header that cannot be read to the end, gives None, and the readers refuse the file.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

_JPEG_FRAME_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
# Progressive frames: libjpeg keeps every coefficient (16 bits a sample) beside the decoded image.
_JPEG_PROGRESSIVE = {0xC2, 0xC6, 0xCA, 0xCE}
# Segments libjpeg reads before the frame header: tables, restart interval, APPn and comments. Any
# other byte pair there (FF 00 included, which libjpeg skips as garbage) makes the size unknowable.
_JPEG_SEGMENTS = {0xC4, 0xCC, 0xDB, 0xDD, *range(0xE0, 0xF0), 0xFE}
_JPEG_MAX_SEGMENTS = 100_000
_TIFF_KINDS = {3: "H", 4: "I", 16: "Q"}  # SHORT, LONG, LONG8: the types a width or height may have
FORMATS = "PNG, JPEG, TIFF, BigTIFF, BMP, PNM/PAM/PFM or WebP"


@dataclass(frozen=True)
class ImageHeader:
    """What a header declares: the size, the samples per pixel (channels) and each sample's width in
    bits; ``floating`` for floating-point samples."""

    width: int
    height: int
    channels: int = 3
    bits: int = 8
    floating: bool = False
    copies: int = 1  # images' worth the decoder holds at once (a progressive JPEG keeps its coefficients)

    @property
    def decoded_bytes(self) -> int:
        """What decoding takes (a sample of under 8 bits decodes to a byte)."""
        return self.width * self.height * self.channels * max(1, (self.bits + 7) // 8) * self.copies


def image_header(path: str | Path) -> ImageHeader | None:
    """The header of the file's format, or None when no header of a known format declares a size."""
    with open(path, "rb") as handle:
        head = handle.read(64)
        try:
            return _header(handle, head)
        except (struct.error, ValueError, OverflowError, IndexError):  # a header cut short or out of range
            return None


def image_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) declared by the file's header, or None when no header of a known format
    declares it."""
    header = image_header(path)
    return None if header is None else (header.width, header.height)


# Channels OpenCV decodes a PNG colour type to: grey, RGB, palette (as RGB), grey+alpha (as RGBA),
# RGBA; a transparency chunk (tRNS) before the pixels makes any of them RGBA.
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 4, 6: 4}
_PNG_MAX_CHUNKS = 10_000


def _png_header(handle: BinaryIO, head: bytes) -> ImageHeader:
    width, height, bits, colour = struct.unpack(">IIBB", head[16:26])
    channels = _PNG_CHANNELS.get(colour, 4)
    at = 8
    for _ in range(_PNG_MAX_CHUNKS):  # the chunks before the pixels: is there a tRNS?
        handle.seek(at)
        length, kind = struct.unpack(">I4s", handle.read(8))
        if kind == b"tRNS":
            channels = 4
        if kind in (b"IDAT", b"IEND"):
            break
        at += 12 + length
    else:
        channels = 4  # too many chunks to read: assume the most
    return ImageHeader(width, height, channels, bits)


def _header(handle: BinaryIO, head: bytes) -> ImageHeader | None:
    if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
        return _png_header(handle, head)
    if head.startswith(b"\xff\xd8"):
        return _jpeg_header(handle)
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return _tiff_header(handle, "<" if head[:2] == b"II" else ">", big=head[2:4] in (b"+\x00", b"\x00+"))
    if head.startswith(b"BM"):
        (header_size,) = struct.unpack("<I", head[14:18])
        if header_size == 12:
            width, height, _, bits = struct.unpack("<HHHH", head[18:26])
        else:
            width, height, _, bits = struct.unpack("<iiHH", head[18:30])
        return ImageHeader(width, abs(height), 4 if bits == 32 else 3)
    if re.match(rb"P[1-7Ff]\s", head[:3]):
        return _pnm_header(handle)
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        size = _webp_size(head)
        return None if size is None else ImageHeader(*size, channels=4)
    return None


def _jpeg_header(handle: BinaryIO) -> ImageHeader | None:
    """The first frame header, found by walking the segments however long the metadata is."""
    at = 2
    for _ in range(_JPEG_MAX_SEGMENTS):
        handle.seek(at)
        marker = handle.read(2)
        if len(marker) < 2 or marker[0] != 0xFF:
            return None
        if marker[1] == 0xFF:  # fill byte
            at += 1
            continue
        (length,) = struct.unpack(">H", handle.read(2))
        if marker[1] in _JPEG_FRAME_MARKERS:
            bits, height, width, channels = struct.unpack(">BHHB", handle.read(6))
            return ImageHeader(width, height, channels, bits, copies=3 if marker[1] in _JPEG_PROGRESSIVE else 1)
        if marker[1] not in _JPEG_SEGMENTS or length < 2:
            return None
        at += 2 + length
    return None


def _tiff_header(handle: BinaryIO, order: str, big: bool) -> ImageHeader | None:
    """The first directory's width and height (256, 257), samples per pixel (277), bits per sample
    (258, the first), sample format (339) and photometric kind (262: a palette decodes to RGB),
    however many entries precede them."""
    handle.seek(8 if big else 4)
    (offset,) = struct.unpack(order + ("Q" if big else "I"), handle.read(8 if big else 4))
    handle.seek(offset)
    count_format, entry_size = ("Q", 20) if big else ("H", 12)
    (count,) = struct.unpack(order + count_format, handle.read(struct.calcsize(count_format)))
    entries = handle.read(entry_size * min(count, 65_535))
    tags = {}
    for k in range(len(entries) // entry_size):
        entry = entries[entry_size * k:entry_size * (k + 1)]
        tag, kind = struct.unpack(order + "HH", entry[:4])
        if tag in (256, 257, 258, 262, 277, 339):
            if tag in tags and tag not in (256, 257):  # libtiff keeps the first
                continue
            if tag in tags or kind not in _TIFF_KINDS:  # a second size, or a type libtiff reads otherwise
                return None
            (values,) = struct.unpack_from(order + ("Q" if big else "I"), entry, 4)
            inline = entry[12:20] if big else entry[8:12]
            if values * struct.calcsize(_TIFF_KINDS[kind]) > len(inline):  # stored elsewhere: read the first
                handle.seek(struct.unpack(order + ("Q" if big else "I"), inline)[0])
                inline = handle.read(8)
            tags[tag] = struct.unpack_from(order + _TIFF_KINDS[kind], inline)[0]
    if 256 not in tags or 257 not in tags:
        return None
    channels = 3 if tags.get(262) == 3 else tags.get(277, 1)
    return ImageHeader(tags[256], tags[257], channels, tags.get(258, 1), floating=tags.get(339, 1) == 3)


def _pnm_header(handle: BinaryIO) -> ImageHeader | None:
    """PBM/PGM/PPM (P1-P6), PFM (PF colour, Pf grey): width, height and (but for PBM) the largest
    value follow the magic, with comments running to the end of a line (\\n or \\r); PAM (P7) names
    them, each once, before ENDHDR."""
    handle.seek(0)
    text = handle.read(4096).decode("latin-1")
    if text.startswith("P7"):
        header, ended, _ = text.partition("ENDHDR")
        fields = dict(re.findall(r"^(WIDTH|HEIGHT|DEPTH|MAXVAL)[ \t]+(\d+)[ \t]*$", header, re.MULTILINE))
        named = re.findall(r"^(WIDTH|HEIGHT)[ \t]", header, re.MULTILINE)
        if not ended or sorted(named) != ["HEIGHT", "WIDTH"] or len(fields) < 2:
            return None
        return ImageHeader(int(fields["WIDTH"]), int(fields["HEIGHT"]), int(fields.get("DEPTH", 4)),
                           16 if int(fields.get("MAXVAL", 65535)) > 255 else 8)
    body = re.sub(r"#[^\r\n]*", " ", text[2:])
    match = re.match(r"\s*(\d+)\s+(\d+)\s(?:\s*(\d+)\s)?", body)  # each number ended by whitespace within what was read
    if not match:
        return None
    width, height, kind = int(match[1]), int(match[2]), text[1]
    if kind in "Ff":
        return ImageHeader(width, height, 3 if kind == "F" else 1, 32, floating=True)
    bits = 16 if kind not in "14" and match[3] and int(match[3]) > 255 else 8
    return ImageHeader(width, height, 3 if kind in "36" else 1, bits)


def _webp_size(head: bytes) -> tuple[int, int] | None:
    chunk = head[12:16]
    if chunk == b"VP8 " and head[23:26] == b"\x9d\x01\x2a":
        width, height = struct.unpack("<HH", head[26:30])
        return width & 0x3FFF, height & 0x3FFF
    if chunk == b"VP8L" and head[20] == 0x2F:
        (bits,) = struct.unpack("<I", head[21:25])
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8X":
        return int.from_bytes(head[24:27], "little") + 1, int.from_bytes(head[27:30], "little") + 1
    return None
