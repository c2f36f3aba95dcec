"""Decodes the 8-bit RGBA PNGs env-server renders, with zlib and numpy only."""

import struct
import zlib

import numpy as np


def decode_rgba(data: bytes) -> np.ndarray:
    """An ``(height, width, 4)`` uint8 array from a non-interlaced 8-bit RGBA PNG."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, width, height = 8, [], 0, 0
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            width, height, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", body)
            if (depth, color, interlace) != (8, 6, 0):
                raise ValueError("only 8-bit RGBA non-interlaced PNGs are supported")
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8).reshape(height, 1 + 4 * width)
    out = np.zeros((height, 4 * width), dtype=np.uint8)
    prev: np.ndarray = np.zeros(4 * width, dtype=np.int32)
    for y in range(height):
        kind, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if kind == 0:
            row = line
        elif kind == 2:
            row = (line + prev) & 0xFF
        else:
            row = np.zeros_like(line)
            for x in range(4 * width):
                left = int(row[x - 4]) if x >= 4 else 0
                up = int(prev[x])
                if kind == 1:
                    predictor = left
                elif kind == 3:
                    predictor = (left + up) // 2
                elif kind == 4:
                    upper_left = int(prev[x - 4]) if x >= 4 else 0
                    p = left + up - upper_left
                    pa, pb, pc = abs(p - left), abs(p - up), abs(p - upper_left)
                    predictor = left if pa <= pb and pa <= pc else (up if pb <= pc else upper_left)
                else:
                    raise ValueError(f"bad PNG filter {kind}")
                row[x] = (line[x] + predictor) & 0xFF
        out[y] = row
        prev = row
    return out.reshape(height, width, 4)
