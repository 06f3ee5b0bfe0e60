"""EXT_meshopt_compression decoding (glTF bufferViews compressed by meshoptimizer/gltfpack).

Written from the extension's specification (KhronosGroup/glTF,
``extensions/2.0/Vendor/EXT_meshopt_compression``, Appendix A "Bitstream" and Appendix B
"Filters"):

* mode ATTRIBUTES (header 0xa0): per-byte zigzag deltas between consecutive elements, stored
  deinterleaved in blocks of groups of 16 elements with 0/2/4/8-bit encodings;
* mode TRIANGLES (header 0xe1): one code byte per triangle with edge and vertex FIFOs;
* mode INDICES (header 0xd1): varint deltas against two baselines;
* filters OCTAHEDRAL, QUATERNION and EXPONENTIAL applied after the ATTRIBUTES decoder.

The attribute decoder only walks the group headers in Python (one step per group of 16
elements, to find where each group starts: a group's size depends on its own sentinels); the
bytes themselves are decoded with vectorised numpy. Every inconsistency raises
:class:`~blendrig.errors.FormatError` (without a path; the glTF reader adds the file and view).
"""

from __future__ import annotations

import numpy as np

from ...errors import FormatError

__all__ = ["decode_view", "decode_attributes", "decode_triangles", "decode_indices", "apply_filter",
           "MODES", "FILTERS"]

MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL")

_ATTR_HEADER, _TRI_HEADER, _IDX_HEADER = 0xA0, 0xE1, 0xD1
_TAIL_MIN = 32  # the attribute stream's tail (baseline element) is padded to at least 32 bytes


def _err(msg: str) -> FormatError:
    return FormatError(None, msg)


def decode_view(data, count: int, stride: int, mode: str, filter: str = "NONE") -> np.ndarray:
    """Decode one compressed bufferView into ``count * stride`` bytes.

    Parameters
    ----------
    data : bytes-like
        The compressed bytes (the extension's buffer range).
    count, stride : int
        Number of elements and bytes per element (``count * stride`` is the view's byteLength).
    mode : "ATTRIBUTES", "TRIANGLES" or "INDICES"
    filter : "NONE", "OCTAHEDRAL", "QUATERNION" or "EXPONENTIAL" (ATTRIBUTES only)

    Returns
    -------
    (count * stride,) uint8 array
    """
    if mode not in MODES:
        raise _err(f"mode must be one of {', '.join(MODES)}; got {mode!r}")
    if filter not in FILTERS:
        raise _err(f"filter must be one of {', '.join(FILTERS)}; got {filter!r}")
    if not isinstance(count, int) or isinstance(count, bool) or count < 0:
        raise _err(f"count must be a non-negative integer; got {count!r}")
    if not isinstance(stride, int) or isinstance(stride, bool):
        raise _err(f"byteStride must be an integer; got {stride!r}")
    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    if mode == "ATTRIBUTES":
        out = decode_attributes(buf, count, stride)
        if filter != "NONE":
            out = apply_filter(out, filter)
        return out.reshape(-1)
    if filter != "NONE":
        raise _err(f"filter {filter} is only allowed with mode ATTRIBUTES; mode is {mode}")
    if stride not in (2, 4):
        raise _err(f"byteStride must be 2 or 4 for mode {mode}; got {stride}")
    idx = decode_triangles(buf, count) if mode == "TRIANGLES" else decode_indices(buf, count)
    return idx.astype("<u2" if stride == 2 else "<u4").view(np.uint8)


# --------------------------------------------------------------------------- mode 0: attributes
def decode_attributes(buf: np.ndarray, count: int, stride: int) -> np.ndarray:
    """Mode ATTRIBUTES: (count, stride) uint8 elements."""
    if stride <= 0 or stride > 256 or stride % 4:
        raise _err(f"byteStride must be a multiple of 4 in 4..256 for mode ATTRIBUTES; got {stride}")
    tail = max(stride, _TAIL_MIN)
    if buf.size < 1 + tail:
        raise _err(f"attribute stream of {buf.size} bytes is shorter than its header and {tail}-byte tail")
    if buf[0] != _ATTR_HEADER:
        raise _err(f"attribute stream header must be 0x{_ATTR_HEADER:02x}; got 0x{int(buf[0]):02x}"
                   + (" (a newer meshoptimizer codec version)" if buf[0] & 0xF0 == 0xA0 else ""))
    end = buf.size - tail
    baseline = buf[buf.size - stride:]
    max_block = min((8192 // stride) & ~15, 256)
    blocks = [(s, min(max_block, count - s)) for s in range(0, count, max_block)]
    # Every group costs at least its 2 header bits: reject absurd counts before any work.
    min_bytes = sum(stride * (((n + 15) // 16 + 3) // 4) for _, n in blocks)
    if 1 + min_bytes > end:
        raise _err(f"attribute stream of {buf.size} bytes is too short for {count} elements of {stride} bytes")
    # Sentinel counts per byte, as prefix sums: a 2-bit group holds 4 + (#fields == 3) bytes,
    # a 4-bit group 8 + (#fields == 15) bytes.
    b = buf.astype(np.int64)
    s2 = ((b >> 6) == 3).astype(np.int64) + (((b >> 4) & 3) == 3) + (((b >> 2) & 3) == 3) + ((b & 3) == 3)
    s4 = ((b >> 4) == 15).astype(np.int64) + ((b & 15) == 15)
    cs2 = np.concatenate([[0], np.cumsum(s2)]).tolist()
    cs4 = np.concatenate([[0], np.cumsum(s4)]).tolist()
    raw = buf.tolist()

    pos = 1
    g_pos: list[int] = []
    g_mode: list[int] = []
    g_row: list[int] = []  # first element (row) of the group in the padded output
    g_col: list[int] = []  # byte within the element
    row0 = 0
    for _, n in blocks:
        groups = (n + 15) // 16
        hdr = (groups + 3) // 4
        for k in range(stride):
            if pos + hdr > end:
                raise _err(f"attribute stream truncated in a block header at byte {pos}")
            header = raw[pos:pos + hdr]
            pos += hdr
            for g in range(groups):
                m = (header[g >> 2] >> ((g & 3) * 2)) & 3
                if m:
                    g_pos.append(pos)
                    g_mode.append(m)
                    g_row.append(row0 + 16 * g)
                    g_col.append(k)
                    if m == 1:
                        if pos + 4 > end:
                            raise _err(f"attribute stream truncated in a data block at byte {pos}")
                        pos += 4 + cs2[pos + 4] - cs2[pos]
                    elif m == 2:
                        if pos + 8 > end:
                            raise _err(f"attribute stream truncated in a data block at byte {pos}")
                        pos += 8 + cs4[pos + 8] - cs4[pos]
                    else:
                        pos += 16
                    if pos > end:
                        raise _err(f"attribute stream truncated in a data block near byte {pos}")
        row0 += 16 * groups
    if pos != end:
        raise _err(f"attribute stream has {end - pos} unexpected bytes before its tail")

    deltas = np.zeros((row0, stride), dtype=np.uint8)
    if g_pos:
        gp = np.asarray(g_pos, dtype=np.int64)
        gm = np.asarray(g_mode, dtype=np.int64)
        gr = np.asarray(g_row, dtype=np.int64)
        gc = np.asarray(g_col, dtype=np.int64)
        j = np.arange(16)
        vals = np.zeros((gp.size, 16), dtype=np.int64)
        for m, bits in ((1, 2), (2, 4)):
            sel = np.flatnonzero(gm == m)
            if sel.size == 0:
                continue
            per = 8 // bits  # fields per byte, most significant first
            src = b[gp[sel, None] + j[None, :] // per]
            shift = (per - 1 - j % per) * bits
            v = (src >> shift[None, :]) & ((1 << bits) - 1)
            sentinel = v == (1 << bits) - 1
            rank = np.cumsum(sentinel, axis=1) - 1
            extra = gp[sel, None] + 2 * bits + rank  # explicit bytes follow the 4 or 8 packed bytes
            v = np.where(sentinel, b[np.where(sentinel, extra, 0)], v)
            vals[sel] = v
        sel = np.flatnonzero(gm == 3)
        if sel.size:
            vals[sel] = b[gp[sel, None] + j[None, :]]
        # zigzag: 2k -> k, 2k+1 -> ~k (8-bit two's complement)
        dz = ((vals >> 1) ^ -(vals & 1)) & 0xFF
        deltas[gr[:, None] + j[None, :], gc[:, None]] = dz.astype(np.uint8)
    # Drop the rows padding each block to whole groups, then chain the deltas from the baseline.
    padded = np.cumsum([0] + [16 * ((n + 15) // 16) for _, n in blocks])
    keep = np.concatenate([np.zeros(0, np.int64)] + [np.arange(n) + padded[i] for i, (_, n) in enumerate(blocks)])
    deltas = deltas[keep]
    deltas[:1] += baseline  # uint8 arithmetic wraps like the codec's
    return np.cumsum(deltas, axis=0, dtype=np.uint8)


# --------------------------------------------------------------------------- mode 1: triangles
def _varint(raw, dp: int, end: int) -> tuple[int, int]:
    v, shift = 0, 0
    while True:
        if dp >= end or shift > 28:
            raise _err("triangle stream: a varint runs past the data")
        byte = raw[dp]
        dp += 1
        v |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return v & 0xFFFFFFFF, dp


def decode_triangles(buf: np.ndarray, count: int) -> np.ndarray:
    """Mode TRIANGLES: (count,) indices of a triangle list."""
    if count % 3:
        raise _err(f"count must be divisible by 3 for mode TRIANGLES; got {count}")
    ntri = count // 3
    if buf.size < 1 + ntri + 16:
        raise _err(f"triangle stream of {buf.size} bytes is too short for {ntri} triangles")
    if buf[0] != _TRI_HEADER:
        raise _err(f"triangle stream header must be 0x{_TRI_HEADER:02x}; got 0x{int(buf[0]):02x}")
    raw = buf.tolist()
    end = len(raw) - 16
    codeaux = raw[end:]
    dp = 1 + ntri
    out = [0] * count
    efa = [0] * 16  # edge FIFO (first vertex), ring buffer
    efb = [0] * 16
    vf = [0] * 16  # vertex FIFO
    eo = vo = 0
    nxt = last = 0
    M = 0xFFFFFFFF
    for t in range(ntri):
        code = raw[1 + t]
        if code < 0xF0:
            e = (eo - 1 - (code >> 4)) & 15
            a, b = efa[e], efb[e]
            y = code & 15
            if y == 0:
                c = nxt
                nxt += 1
                vf[vo] = c
                vo = (vo + 1) & 15
            elif y < 13:
                c = vf[(vo - 1 - y) & 15]
            else:
                if y == 15:
                    v, dp = _varint(raw, dp, end)
                    last = (last + ((v >> 1) ^ -(v & 1))) & M
                else:
                    last = (last + (1 if y == 14 else -1)) & M
                c = last
                vf[vo] = c
                vo = (vo + 1) & 15
            efa[eo], efb[eo] = c, b
            eo = (eo + 1) & 15
            efa[eo], efb[eo] = a, c
            eo = (eo + 1) & 15
        else:
            y = code & 15
            if y < 14:
                z, w = codeaux[y] >> 4, codeaux[y] & 15
                a = nxt
                nxt += 1
                zw_explicit = False
            else:
                if dp >= end:
                    raise _err("triangle stream: the data runs out")
                zw = raw[dp]
                dp += 1
                if zw == 0:
                    nxt = 0
                z, w = zw >> 4, zw & 15
                zw_explicit = True
                if y == 14:
                    a = nxt
                    nxt += 1
                else:
                    v, dp = _varint(raw, dp, end)
                    last = (last + ((v >> 1) ^ -(v & 1))) & M
                    a = last
            res = []
            for f in (z, w):
                if f == 0:
                    res.append(nxt)
                    nxt += 1
                elif f < 15 or not zw_explicit:
                    res.append(vf[(vo - f) & 15])
                else:
                    v, dp = _varint(raw, dp, end)
                    last = (last + ((v >> 1) ^ -(v & 1))) & M
                    res.append(last)
            b, c = res
            for p, q in ((b, a), (c, b), (a, c)):
                efa[eo], efb[eo] = p, q
                eo = (eo + 1) & 15
            vf[vo] = a
            vo = (vo + 1) & 15
            for f, v_ in ((z, b), (w, c)):
                if f == 0 or (zw_explicit and f == 15):
                    vf[vo] = v_
                    vo = (vo + 1) & 15
        out[3 * t:3 * t + 3] = (a, b, c)
    if dp != end:
        raise _err(f"triangle stream has {end - dp} unused data bytes")
    return np.asarray(out, dtype=np.int64) & M


# --------------------------------------------------------------------------- mode 2: indices
def decode_indices(buf: np.ndarray, count: int) -> np.ndarray:
    """Mode INDICES: (count,) indices (two delta baselines, varint-coded)."""
    if buf.size < 1 + count + 4:
        raise _err(f"index stream of {buf.size} bytes is too short for {count} indices")
    if buf[0] != _IDX_HEADER:
        raise _err(f"index stream header must be 0x{_IDX_HEADER:02x}; got 0x{int(buf[0]):02x}")
    data = buf[1:buf.size - 4].astype(np.int64)
    stops = np.flatnonzero(data < 0x80)
    if stops.size != count or (count and stops[-1] != data.size - 1) or (count == 0 and data.size):
        raise _err(f"index stream holds {stops.size} varints in {data.size} bytes; expected {count} filling it")
    if count == 0:
        return np.zeros(0, np.int64)
    starts = np.concatenate([[0], stops[:-1] + 1])
    if np.any(stops - starts > 4):
        raise _err("index stream: a varint is longer than 5 bytes")
    which = np.repeat(np.arange(count), stops - starts + 1)
    shift = 7 * (np.arange(data.size) - starts[which])
    v = np.zeros(count, np.int64)
    np.add.at(v, which, (data & 0x7F) << shift)
    v &= 0xFFFFFFFF
    base = v & 1
    delta = (v >> 2) ^ -((v >> 1) & 1)
    out = np.empty(count, np.int64)
    for k in (0, 1):
        sel = base == k
        out[sel] = np.cumsum(delta[sel])
    return out & 0xFFFFFFFF


# --------------------------------------------------------------------------- filters
def _round_away(x: np.ndarray) -> np.ndarray:
    # the codec rounds half away from zero: int(x + copysign(0.5, x))
    return np.trunc(x + np.where(x >= 0, np.float32(0.5), np.float32(-0.5))).astype(np.int64)


def apply_filter(elems: np.ndarray, filter: str) -> np.ndarray:
    """Apply a decoding filter to (count, stride) uint8 elements; returns the same shape."""
    count, stride = elems.shape
    f32 = np.float32
    if filter == "OCTAHEDRAL":
        if stride not in (4, 8):
            raise _err(f"filter OCTAHEDRAL needs byteStride 4 or 8; got {stride}")
        dt = np.dtype("<i1") if stride == 4 else np.dtype("<i2")
        q = np.ascontiguousarray(elems).view(dt).reshape(count, 4)
        top = f32(127.0 if stride == 4 else 32767.0)
        x, y = q[:, 0].astype(f32), q[:, 1].astype(f32)
        # the third component encodes 1.0 at the element's bit depth (Appendix B, filter 1)
        z = q[:, 2].astype(f32) - np.abs(x) - np.abs(y)
        t = np.minimum(z, f32(0))
        x = x + np.where(x >= 0, t, -t)
        y = y + np.where(y >= 0, t, -t)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = top / np.sqrt(x * x + y * y + z * z)
            res = [np.nan_to_num(c * s) for c in (x, y, z)]
        out = np.empty_like(q)
        lim = int(top)
        for i, c in enumerate(res):
            out[:, i] = np.clip(_round_away(c), -lim - 1, lim)
        out[:, 3] = q[:, 3]
        return out.view(np.uint8).reshape(count, stride)
    if filter == "QUATERNION":
        if stride != 8:
            raise _err(f"filter QUATERNION needs byteStride 8; got {stride}")
        q = np.ascontiguousarray(elems).view("<i2").reshape(count, 4).astype(np.int64)
        one = (q[:, 3] | 3).astype(f32)
        with np.errstate(divide="ignore", invalid="ignore"):
            ss = f32(1.0 / np.sqrt(2.0)) / one
            xyz = [np.nan_to_num(q[:, i].astype(f32) * ss) for i in range(3)]
        ww = f32(1) - xyz[0] * xyz[0] - xyz[1] * xyz[1] - xyz[2] * xyz[2]
        w = np.sqrt(np.maximum(ww, f32(0)))
        qc = q[:, 3] & 3
        out = np.empty((count, 4), dtype="<i2")
        rows = np.arange(count)
        for i, c in enumerate(xyz):
            out[rows, (qc + 1 + i) & 3] = np.clip(_round_away(c * f32(32767)), -32768, 32767)
        out[rows, qc] = np.clip(_round_away(w * f32(32767)), -32768, 32767)
        return out.view(np.uint8).reshape(count, stride)
    if filter == "EXPONENTIAL":
        if stride % 4:
            raise _err(f"filter EXPONENTIAL needs a byteStride divisible by 4; got {stride}")
        v = np.ascontiguousarray(elems).view("<i4").reshape(-1).astype(np.int64)
        e = v >> 24
        m = ((v & 0xFFFFFF) ^ 0x800000) - 0x800000  # sign-extend the 24-bit mantissa
        # 2^e * m is exact in float32 for |m| < 2^24 and e in [-100, 100]
        with np.errstate(over="ignore", under="ignore"):
            r = np.ldexp(m.astype(np.float64), e).astype("<f4")
        return r.view(np.uint8).reshape(count, stride)
    if filter == "NONE":
        return elems
    raise _err(f"filter must be one of {', '.join(FILTERS)}; got {filter!r}")
