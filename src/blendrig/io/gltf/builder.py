"""Appending arrays to a glTF document (private): the buffer builder every glTF writer uses (new
file, in-place edit, skin, VRM), with the accessor bounds glTF asks for."""

from __future__ import annotations

from typing import Any

import numpy as np

FLOAT, UINT, USHORT = 5126, 5125, 5123
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENT = {np.dtype(np.float32): FLOAT, np.dtype(np.uint32): UINT, np.dtype(np.uint16): USHORT}
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}


class _Builder:
    """Appends arrays to one binary buffer and records their bufferViews and accessors in ``doc``.

    Existing entries are never touched: new views and accessors are appended, so the indices of
    everything already in the document stay valid (what in-place editing needs).
    """

    def __init__(self, doc: dict, blob: bytearray, buffer: int = 0):
        self.doc, self.blob, self.buffer = doc, blob, buffer
        self._zeros: dict[tuple, int] = {}
        doc.setdefault("bufferViews", [])
        doc.setdefault("accessors", [])

    def view(self, data: np.ndarray, target: int | None = None) -> int:
        raw = np.ascontiguousarray(data).tobytes()
        self.blob.extend(b"\0" * (-len(self.blob) % 4))  # 4-byte alignment covers every component type
        bv: dict[str, Any] = {"buffer": self.buffer, "byteOffset": len(self.blob), "byteLength": len(raw)}
        if target is not None:
            bv["target"] = target
        self.blob.extend(raw)
        self.doc["bufferViews"].append(bv)
        return len(self.doc["bufferViews"]) - 1

    def _add(self, acc: dict) -> int:
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def accessor(self, arr: np.ndarray, *, target: int | None = None, bounds: bool = False) -> int:
        """A dense accessor of ``arr`` (float32, uint32 or uint16; shape (n,) or (n, c))."""
        arr = np.ascontiguousarray(arr)
        acc: dict[str, Any] = {
            "bufferView": self.view(arr, target), "componentType": _COMPONENT[arr.dtype],
            "count": int(arr.shape[0]), "type": _TYPE[1 if arr.ndim == 1 else arr.shape[1]],
        }
        if bounds:
            acc["min"], acc["max"] = _bounds(arr)
        return self._add(acc)

    def morph(self, d: np.ndarray, *, sparse, bounds: bool) -> int:
        """A morph-target accessor (V, c) float32, sparse when that is smaller (or forced).

        A sparse accessor without a bufferView starts as zeros and stores only the rows that
        move (glTF 2.0 §3.6.2.3); its indices are ascending UNSIGNED_SHORT or UNSIGNED_INT.
        """
        d = np.ascontiguousarray(d, dtype=np.float32)
        V, c = d.shape
        rows = np.flatnonzero(np.any(d != 0, axis=1))
        itype = np.uint16 if V <= 65536 else np.uint32
        sparse_bytes = rows.size * (np.dtype(itype).itemsize + 4 * c) + 8
        use_sparse = sparse is True or (sparse == "auto" and sparse_bytes < d.nbytes)
        if not use_sparse:
            return self.accessor(d, target=ARRAY_BUFFER, bounds=bounds)
        acc: dict[str, Any] = {"componentType": FLOAT, "count": V, "type": _TYPE[c]}
        if rows.size:
            acc["sparse"] = {
                "count": int(rows.size),
                "indices": {"bufferView": self.view(rows.astype(itype)), "componentType": _COMPONENT[np.dtype(itype)]},
                "values": {"bufferView": self.view(d[rows])},
            }
        if bounds:
            acc["min"], acc["max"] = _bounds(d)  # over all V rows, the implicit zeros included
        return self._add(acc)

    def zeros(self, count: int, type_: str, *, bounds: bool = False) -> int:
        """An all-zero FLOAT accessor with no data (allowed: no bufferView means zeros); shared."""
        key = (int(count), type_, bounds)
        if key in self._zeros:
            return self._zeros[key]
        acc: dict[str, Any] = {"componentType": FLOAT, "count": int(count), "type": type_}
        if bounds:  # POSITION accessors need min/max, zeros or not
            acc["min"] = acc["max"] = [0.0] * {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[type_]
        self._zeros[key] = self._add(acc)
        return self._zeros[key]


def _bounds(arr: np.ndarray) -> tuple[list, list]:
    a = arr.reshape(arr.shape[0], -1)
    cast = float if a.dtype.kind == "f" else int
    return [cast(v) for v in a.min(axis=0)], [cast(v) for v in a.max(axis=0)]
