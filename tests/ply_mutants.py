"""Mutations of valid PLY files, shared by tests/test_ply_fuzz.py (Hypothesis draws the
choices) and benchmarks/fuzz_cli.py (a seeded ``random.Random`` does).

Each mutant says whether it must be refused: one change a reader can always detect (a
count, a truncation, a structural header line, a binary type or body size change) as
opposed to one that yields another valid file (a flipped float bit, a new comment). Two
such changes can cancel out (a 3-byte splice into the vertex rows and a ``uchar`` -> ``int``
change of a later property make a valid file), and a flipped or spliced header byte can
change a count, so only a mutant with exactly one structural change and no other change
(but flipped bits in a binary body) must be refused.
"""

from __future__ import annotations

import re
from collections.abc import Callable

HEADER_LINES = [
    b"comment end_header",
    b"comment x",
    b"obj_info y",
    b"end_header",
    b"element vertex 3",
    b"element extra 1000000000000",
    b"element face 2",
    b"property float x",
    b"property uchar opacity",
    b"property double q",
    b"property list uchar int vertex_indices",
    b"property list float float bad",
    b"format ascii 1.0",
    b"format binary_big_endian 1.0",
    b"",
    b"   ",
    b"element",
    b"property",
]
TYPES = [b"float", b"double", b"uchar", b"char", b"int", b"uint", b"short", b"float64", b"int8"]
SIZES = {b"float": 4, b"float32": 4, b"double": 8, b"float64": 8, b"uchar": 1, b"char": 1,
         b"int8": 1, b"uint8": 1, b"short": 2, b"ushort": 2, b"int": 4, b"uint": 4}  # fmt: skip
KINDS = ["flip", "truncate", "insert", "remove", "dup", "count", "type", "splice"]
COUNTS = [0, 1, 2, 5, 7, 10**12, -1]  # -1: twice the old count


def _benign(line: bytes) -> bool:
    """A header line whose insertion or removal leaves the data as it was."""
    return not line.strip() or line.split()[0] in (b"comment", b"obj_info")


def mutate(seed: bytes, pick: Callable[[int, int], int]) -> tuple[bytes, bool]:
    """One to three mutations of ``seed``; ``pick(a, b)`` returns an int in ``[a, b]``.

    Returns:
        The mutant and whether a correct reader must refuse it (or read it unchanged).
    """
    data = bytearray(seed)
    split = seed.index(b"end_header") + len(b"end_header\n")
    binary = b"format ascii" not in seed[:split]
    structural, other = 0, False
    for _ in range(pick(1, 3)):
        kind = KINDS[pick(0, len(KINDS) - 1)]
        lines = bytes(data[:split]).split(b"\n")
        if kind == "flip" and data:
            i = pick(0, len(data) - 1)
            data[i] ^= 1 << pick(0, 7)
            other |= not binary or i < split
        elif kind == "truncate":
            cut = pick(0, len(data))
            structural += cut < len(data)
            data = data[:cut]
            split = min(split, cut)
        elif kind in ("insert", "remove", "dup") and len(lines) > 2:
            i = pick(1, len(lines) - 2)
            if kind == "insert":
                line = HEADER_LINES[pick(0, len(HEADER_LINES) - 1)]
                lines.insert(i, line)
            elif kind == "remove":
                line = lines.pop(i)
            else:
                line = lines[i]
                lines.insert(i, line)
            structural += not _benign(line)
            head = b"\n".join(lines)
            data = bytearray(head) + data[split:]
            split = len(head)
        elif kind == "count":
            counts = list(re.finditer(rb"element \S+ (\d+)", bytes(data[:split])))
            if counts:
                m = counts[pick(0, len(counts) - 1)]
                new = COUNTS[pick(0, len(COUNTS) - 1)]
                old = int(m.group(1))
                new = new if new >= 0 else 2 * old
                structural += new != old
                text = str(new).encode()
                data[m.start(1) : m.end(1)] = text
                split += len(text) - (m.end(1) - m.start(1))
        elif kind == "type":
            props = list(re.finditer(rb"property (\w+) ", bytes(data[:split])))
            if props:
                m = props[pick(0, len(props) - 1)]
                new = TYPES[pick(0, len(TYPES) - 1)]
                resized = binary and SIZES.get(m.group(1)) != SIZES[new]
                structural += resized
                other |= not resized and m.group(1) != new  # the values read change
                data[m.start(1) : m.end(1)] = new
                split += len(new) - (m.end(1) - m.start(1))
        elif kind == "splice" and data:
            i = pick(0, len(data))
            n = pick(1, 16)
            data[i:i] = bytes(pick(0, 255) for _ in range(n))
            structural += binary and i >= split
            other |= not binary or i < split
            split += n if i < split else 0
    return bytes(data), structural == 1 and not other


# Degenerate geometry: values a reader accepts (finite, or for log-scales finite or beyond
# float32's exp) that once made compact hang, overflow or write NaN (issue 30).
HUGE = [3e38, -3e38, 1e30, -1e30, 1e10, -1e10]
DENORMAL = [1e-40, -1e-40, 1.4e-45, -1.4e-45, 1e-38, 0.0, -0.0]
LOG_SCALES = [88.72283, 88.7229, 88.0, 60.0, 100.0, 1e30, 3e38, -88.0, -100.0, -1e30, -3e38,
              1e-40, 0.0]  # fmt: skip
OPACITIES = [1e30, -1e30, 3e38, -3e38, 100.0, -100.0, 20.0, -20.0, 1e-40]
DEGENERATE = ["one-centre", "all-minus-zero", "identical", "groups", "log-scales",
              "denormals", "rotations", "opacities", "behind", "on-camera-plane",
              "huge-means", "tiny-extent", "huge-sh"]  # fmt: skip


def degenerate(params: dict, pick: Callable[[int, int], int]) -> list[str]:
    """Change the float32 arrays ``params`` (GaussianSet.param_arrays() copies: means,
    quats, log_scales, opacity_logits, sh_dc, sh_rest) in place by one to three degenerate
    edits, on all rows, a share of them or one. Returns the edits' names."""
    n = len(params["means"])
    done = []
    for _ in range(pick(1, 3)):
        kind = DEGENERATE[pick(0, len(DEGENERATE) - 1)]
        done.append(kind)
        span = pick(0, 2)  # all rows, every k-th row, one row
        rows = slice(None) if span == 0 else slice(pick(0, n - 1), None, pick(2, 50))
        if span == 2:
            rows = slice(pick(0, n - 1), None, n)
        m, q, ls = params["means"], params["quats"], params["log_scales"]
        if kind == "one-centre":
            m[rows] = m[pick(0, n - 1)]
        elif kind == "all-minus-zero":
            for v in params.values():
                v[rows] = -0.0
        elif kind == "identical":
            src = pick(0, n - 1)
            for v in params.values():
                v[rows] = v[src]
        elif kind == "groups":  # a few centres, each shared by many
            k = pick(1, 8)
            centres = m[[pick(0, n - 1) for _ in range(k)]]
            off = pick(0, k)
            m[:] = centres[[(i * 7 + off) % k for i in range(n)]]
        elif kind == "log-scales":
            ls[rows, pick(0, 2)] = LOG_SCALES[pick(0, len(LOG_SCALES) - 1)]
        elif kind == "denormals":
            name = list(params)[pick(0, len(params) - 1)]
            if params[name].size:
                params[name][rows] = DENORMAL[pick(0, len(DENORMAL) - 1)]
        elif kind == "rotations":
            vals = [0.0, 1e30, -3e38, 1e-40, 3e38]
            if pick(0, 1):
                q[rows] = vals[pick(0, len(vals) - 1)]
            else:
                q[rows, pick(0, 3)] = vals[pick(0, len(vals) - 1)]
        elif kind == "opacities":
            params["opacity_logits"][rows] = OPACITIES[pick(0, len(OPACITIES) - 1)]
        elif kind == "behind":
            m[rows, 2] = -abs(m[rows, 2]) - 0.5
        elif kind == "on-camera-plane":
            m[rows, 2] = 0.0
        elif kind == "huge-means":
            m[rows, pick(0, 2)] = HUGE[pick(0, len(HUGE) - 1)]
        elif kind == "tiny-extent":  # distinct centres only denormals apart
            m[:] = (m - m[0]) * 1e-38
        elif kind == "huge-sh":
            name = "sh_dc" if pick(0, 1) or not params["sh_rest"].size else "sh_rest"
            params[name][rows] = HUGE[pick(0, len(HUGE) - 1)]
    return done
