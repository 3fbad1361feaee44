"""Which PNG files a frame may keep as they are, checked from their bytes alone (nothing is decoded here).

A reader that decodes a frame from a PNG can hand the file's bytes on with the pixels
(:attr:`react_sg_client.session.Frame.png`), so that a store keeps what the robot wrote instead of encoding the
same pixels again (the encode was most of the service's store step). Only a plain PNG qualifies: 8-bit RGB
(colour type 2, what a decode to RGB gives back unchanged) of the frame's size, every chunk whole with its CRC
right, no animation, nothing after ``IEND``, and no larger than its raw pixels plus room for metadata. Anything
else is encoded again from the decoded pixels, as before.
"""

from __future__ import annotations

import zlib

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Metadata (an ICC profile, text) a kept PNG may carry beyond the size of its raw pixels.
METADATA_ALLOWANCE = 64 * 1024
_RGB_TRUECOLOR = 2
# APNG's chunks: a browser would show the animation, while a decode gives its first frame only.
_ANIMATION_CHUNKS = (b"acTL", b"fcTL", b"fdAT")


def max_kept_bytes(width: int, height: int) -> int:
    """Largest PNG of a ``width`` x ``height`` RGB frame that :func:`is_plain_rgb_png` accepts."""
    return 3 * width * height + METADATA_ALLOWANCE


def is_plain_rgb_png(data: bytes, width: int, height: int) -> bool:
    """Whether ``data`` is a whole, plain 8-bit RGB PNG of ``width`` x ``height`` (see the module docstring).

    Walks the chunks and checks each one's CRC (a decoder may skip that for image data; a browser does not).
    """
    if not isinstance(data, bytes) or len(data) > max_kept_bytes(width, height) or not data.startswith(PNG_SIGNATURE):
        return False
    view = memoryview(data)
    position, first = len(PNG_SIGNATURE), True
    while position + 12 <= len(data):
        length = int.from_bytes(view[position : position + 4], "big")
        kind = bytes(view[position + 4 : position + 8])
        end = position + 12 + length
        if end > len(data) or zlib.crc32(view[position + 4 : end - 4]) != int.from_bytes(view[end - 4 : end], "big"):
            return False
        if first:
            if kind != b"IHDR" or length != 13 or not _plain_header(view[position + 8 : end - 4], width, height):
                return False
            first = False
        elif kind in _ANIMATION_CHUNKS:
            return False
        elif kind == b"IEND":
            return end == len(data)
        position = end
    return False  # no IEND: cut short


def _plain_header(ihdr: memoryview, width: int, height: int) -> bool:
    """IHDR: this size, bit depth 8, truecolour RGB, the standard compression and filter, interlace either way."""
    return (
        int.from_bytes(ihdr[0:4], "big") == width
        and int.from_bytes(ihdr[4:8], "big") == height
        and tuple(ihdr[8:12]) == (8, _RGB_TRUECOLOR, 0, 0)
        and ihdr[12] in (0, 1)
    )
