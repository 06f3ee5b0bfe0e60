"""Restore a rig written by blendrig from ``mesh.extras.blendrig`` (schema: :mod:`.gltf_write`).

The extras say which morph targets are base targets (the first K), in-betweens and
combinations; ``vertex_map`` merges the vertices split at uv seams back into the original ones;
the stored deltas of base targets and in-betweens are the *masked* ones (what a plain player
needs), so they are divided by the mask again where it is non-zero.
"""

from __future__ import annotations

import numpy as np

from ...errors import FormatError
from ...rig import COMBINATION_METHODS, Combination, Inbetween, PoseCorrective
from .nodes import numbers

__all__ = ["restore_part", "rig_extras"]


def _index_array(f, br: dict, key: str, where: str, n: int) -> np.ndarray:
    a = np.asarray(f.acc(br[key]))
    if a.ndim != 1 or a.dtype.kind not in "ui" or a.size != n:
        raise FormatError(f.path, f"{where}.{key} must be a SCALAR integer accessor of {n} elements; got {a.dtype} {a.shape}")
    return a.astype(np.int64)


def restore_part(f, mi: int, br: dict, pd: dict, order_ref: list[str]) -> dict:
    """Merge split vertices back (``vertex_map``) and read the part's masks and polygon ids."""
    where = f"meshes[{mi}].extras.blendrig"
    n = pd["positions"].shape[0]
    pd = dict(pd, br=br, masks={}, polygon_ids=None)
    first = np.arange(n)
    if br.get("vertex_map") is not None:
        vm = _index_array(f, br, "vertex_map", where, n)
        S = br.get("source_vertices")
        if isinstance(S, bool) or not isinstance(S, int) or S < 0:
            raise FormatError(f.path, f"{where}.source_vertices must be a non-negative integer; got {S!r}")
        if vm.size and (vm.min() < 0 or vm.max() >= S):
            raise FormatError(f.path, f"{where}.vertex_map must lie in 0..{S - 1}; got {vm.min()}..{vm.max()}")
        first = np.full(S, -1, np.int64)
        first[vm[::-1]] = np.arange(n)[::-1]  # the first glTF vertex of each original vertex
        if (first < 0).any():
            raise FormatError(f.path, f"{where}.vertex_map misses original vertices, e.g. {int(np.flatnonzero(first < 0)[0])}")
        pd["positions"] = pd["positions"][first]
        pd["deltas"] = pd["deltas"][:, first]
        pd["faces"] = vm[pd["faces"]]
        pd["vertex_first"] = first  # the glTF vertex kept for each vertex (the skin reads it too)
    masks = br.get("masks") or {}
    if not isinstance(masks, dict):
        raise FormatError(f.path, f"{where}.masks must be an object {{target: accessor}}")
    for name, acc in masks.items():
        m = np.asarray(f.acc(acc), dtype=np.float64)
        if m.shape != (n,) or not np.isfinite(m).all():
            raise FormatError(f.path, f"{where}.masks[{name!r}] must be {n} finite SCALAR values; got shape {m.shape}")
        pd["masks"][name] = m[first]
    if br.get("polygon_ids") is not None:
        pd["polygon_ids"] = _index_array(f, br, "polygon_ids", where, pd["faces"].shape[0])
    return pd


def _rules(f, br: dict, names: list[str], n_all: int):
    where = "extras.blendrig"
    K = len(names)
    inb, comb, used = [], [], set(range(K))
    for key in ("inbetweens", "combinations"):
        if not isinstance(br.get(key) or [], list):
            raise FormatError(f.path, f"{where}.{key} must be a list")
    for j, e in enumerate(br.get("inbetweens") or []):
        if not isinstance(e, dict) or e.get("target") not in names:
            raise FormatError(f.path, f"{where}.inbetweens[{j}] must name one of the targets; got {e!r}")
        w, k = e.get("weight"), e.get("index")
        if isinstance(w, bool) or not isinstance(w, (int, float)):
            raise FormatError(f.path, f"{where}.inbetweens[{j}].weight must be a number; got {w!r}")
        inb.append((e["target"], float(w), k))
    for j, e in enumerate(br.get("combinations") or []):
        members = e.get("members") if isinstance(e, dict) else None
        if not isinstance(members, list) or not all(m in names for m in members):
            raise FormatError(f.path, f"{where}.combinations[{j}].members must list targets; got {members!r}")
        method = e.get("method", "product")
        if method not in COMBINATION_METHODS:
            raise FormatError(f.path, f"{where}.combinations[{j}].method must be one of {', '.join(COMBINATION_METHODS)}; got {method!r}")
        comb.append((tuple(members), method, e.get("index")))
    more = _more_rules(f, br, names)
    for k in [x[2] for x in inb] + [x[2] for x in comb] + more["indices"]:
        if isinstance(k, bool) or not isinstance(k, int) or not K <= k < n_all or k in used:
            raise FormatError(f.path, f"{where}: morph target index {k!r} must be unique and in {K}..{n_all - 1}")
        used.add(k)
    if len(used) != n_all:
        raise FormatError(f.path, f"{where} describes {len(used)} of the mesh's {n_all} morph targets")
    return inb, comb, more


def _number(f, v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise FormatError(f.path, f"{where} must be a finite number; got {v!r}")
    return float(v)


def _more_rules(f, br: dict, names: list[str]) -> dict:
    """The combinations' own in-betweens and the pose correctives of the extras (schema in
    :mod:`.gltf_write`): {"indices": their morph targets, "combination_inbetweens": per
    combination [(weight, index)], "correctives": [(name, drivers, poses, kernel, width,
    polynomial, [(pose, index)])]}."""
    where = "extras.blendrig"
    cinb, idx = [], []
    for j, e in enumerate(br.get("combinations") or []):
        items = e.get("inbetweens") or []
        if not isinstance(items, list):
            raise FormatError(f.path, f"{where}.combinations[{j}].inbetweens must be a list")
        got = []
        for i, x in enumerate(items):
            if not isinstance(x, dict):
                raise FormatError(f.path, f"{where}.combinations[{j}].inbetweens[{i}] must be an object {{weight, index}}")
            got.append((_number(f, x.get("weight"), f"{where}.combinations[{j}].inbetweens[{i}].weight"), x.get("index")))
            idx.append(x.get("index"))
        cinb.append(got)
    pcs = []
    raw = br.get("correctives") or []
    if not isinstance(raw, list):
        raise FormatError(f.path, f"{where}.correctives must be a list")
    for j, e in enumerate(raw):
        at = f"{where}.correctives[{j}]"
        if not isinstance(e, dict) or not isinstance(e.get("name"), str):
            raise FormatError(f.path, f"{at} must be an object with a name; got {e!r:.80}")
        drivers = e.get("drivers")
        if not isinstance(drivers, list) or not drivers or not all(m in names for m in drivers):
            raise FormatError(f.path, f"{at}.drivers must list targets; got {drivers!r:.80}")
        poses = e.get("poses")
        if not isinstance(poses, list) or not poses or not all(isinstance(p, list) and len(p) == len(drivers) for p in poses):
            raise FormatError(f.path, f"{at}.poses must be a list of {len(drivers)}-number lists")
        P = np.array([[_number(f, v, f"{at}.poses") for v in p] for p in poses])
        poly = e.get("polynomial")
        if poly is not None and not isinstance(poly, bool):
            raise FormatError(f.path, f"{at}.polynomial must be true, false or null; got {poly!r}")
        terms = e.get("terms") or []
        if not isinstance(terms, list) or not all(isinstance(t, dict) for t in terms):
            raise FormatError(f.path, f"{at}.terms must be a list of {{pose, index}}")
        tt = []
        for i, t in enumerate(terms):
            pose = t.get("pose")
            if isinstance(pose, bool) or not isinstance(pose, int) or not 0 <= pose < len(P):
                raise FormatError(f.path, f"{at}.terms[{i}].pose must be a pose index 0..{len(P) - 1}; got {pose!r}")
            tt.append((pose, t.get("index")))
            idx.append(t.get("index"))
        pcs.append((e["name"], tuple(drivers), P, e.get("kernel", "gaussian"),
                    _number(f, e.get("width", 1.0), f"{at}.width"), poly, tt))
    return {"indices": idx, "combination_inbetweens": cinb, "correctives": pcs}


def rig_extras(f, chosen, parts_data, names, order_ref, deltas, dw) -> dict:
    """The Rig keyword arguments restored from the first part's extras (and every part's masks)."""
    br = parts_data[0][1]["br"]
    where = "extras.blendrig"
    K = len(names)
    inb, comb, more = _rules(f, br, names, len(order_ref))
    sizes = [pd["positions"].shape[0] for _, pd in parts_data]
    mask_names = {n for _, pd in parts_data for n in pd.get("masks", {})}
    unknown = sorted(mask_names - set(names))
    if unknown:
        raise FormatError(f.path, f"{where}.masks names unknown targets {unknown}")
    masks = [None] * K
    for name in mask_names:
        masks[names.index(name)] = np.concatenate([pd.get("masks", {}).get(name, np.ones(s)) for (_, pd), s in zip(parts_data, sizes)])
    deltas = np.array(deltas)

    def unmask(d, m):
        return np.where(m[:, None] != 0, d / np.where(m == 0, 1.0, m)[:, None], 0.0)

    for k, m in enumerate(masks):
        if m is not None:
            deltas[k] = unmask(deltas[k], m)
    inbetweens = []
    for target, w, k in inb:
        m = masks[names.index(target)]
        inbetweens.append(Inbetween(target, w, deltas[k] if m is None else unmask(deltas[k], m)))
    cinb = more["combination_inbetweens"]
    combinations = [Combination(members, deltas[k], method, tuple((w, deltas[i]) for w, i in (cinb[j] if j < len(cinb) else [])))
                    for j, (members, method, k) in enumerate(comb)]
    correctives = []
    for name, drivers, P, kernel, width, poly, terms in more["correctives"]:
        D = np.zeros((len(P),) + deltas.shape[1:])
        for pose, i in terms:
            D[pose] = deltas[i]
        correctives.append(PoseCorrective(name, drivers, P, D, kernel, width, poly, tuple(sorted(p for p, _ in terms))))
    limits = np.tile([0.0, 1.0], (K, 1))
    lim = br.get("limits") or {}
    if not isinstance(lim, dict):
        raise FormatError(f.path, f"{where}.limits must be an object {{target: [min, max]}}")
    for name, v in lim.items():
        if name not in names:
            raise FormatError(f.path, f"{where}.limits names unknown target {name!r}")
        limits[names.index(name)] = numbers(v, 2, f"{where}.limits[{name!r}]", f.path)
    muted_names = br.get("muted") or []
    if not isinstance(muted_names, list) or not all(isinstance(n, str) and n in names for n in muted_names):
        raise FormatError(f.path, f"{where}.muted must list target names; got {muted_names!r}")
    units = br.get("units")
    meta = br.get("metadata") or {}
    if not isinstance(meta, dict) or not (units is None or isinstance(units, str)):
        raise FormatError(f.path, f"{where}.metadata must be an object and units a string")
    poly = [pd.get("polygon_ids") for _, pd in parts_data]
    if dw is not None:
        # mesh.weights are derived weights: a target with in-betweens has its slider value spread
        # over its knots as hat weights, and w = sum_j x_j c_j recovers it (as for animations)
        slider = np.array(dw[:K], dtype=np.float64)
        for target, w, k in inb:
            slider[names.index(target)] += w * dw[k]
        dw = slider
    return {
        "deltas": deltas[:K], "inbetweens": tuple(inbetweens), "combinations": tuple(combinations),
        "correctives": tuple(correctives),
        "limits": limits, "muted": np.array([n in set(muted_names) for n in names], dtype=bool),
        "masks": tuple(masks), "units": units, "metadata": meta,
        "polygon_ids": np.concatenate(poly) if poly and all(p is not None for p in poly) else None,
        "default_weights": dw,
    }
