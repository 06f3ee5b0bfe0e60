"""Write a rig (and optionally its weight animation) as glTF 2.0: .glb, or .gltf with the buffer
embedded as a data URI.

Layout (ARCHITECTURE.md, "glTF extras"): one mesh and one node per :class:`~blendrig.rig.Part`,
one triangle primitive each, with POSITION, NORMAL (vertex normals of the neutral), TEXCOORD_0
(when the rig has uvs) and indices. The morph targets are the K base targets, then the
in-betweens (``<target>@<weight:.2f>``), then the combination shapes (``a*b[*c]``), in the order
of :func:`blendrig.evaluate.expanded_names`, each with POSITION and NORMAL deltas. Stored deltas
are the masked ones (what :func:`blendrig.evaluate.basis` uses), so a plain player shows what
:func:`blendrig.evaluate` computes; ``mesh.extras.blendrig`` records the rules so that the
blendrig reader restores the rig:

``{"format_version": 1, "part", "targets", "inbetweens": [{"target", "weight", "index"}],
"combinations": [{"members", "method", "index"}], "limits" (non-default only), "muted",
"masks": {name: accessor}, "units", "vertex_map": accessor, "source_vertices",
"polygon_ids": accessor, "metadata"}``

Combinations with their own in-betweens (paper 001 §3.3) add ``"inbetweens": [{"weight",
"index"}]`` to their entry (the morph targets ``a*b@0.50``, after all combinations); pose-space
correctives (001 §6.3) add ``"correctives": [{"name", "drivers", "poses", "kernel", "width",
"polynomial", "terms": [{"pose", "index"}]}]``: the keyed poses are in the extras, and each
sculpted pose's delta is a morph target (``name#p``, last) whose weight in ``mesh.weights`` and in
the animation is its RBF cardinal function, so a plain player shows the corrective at the keys.

Vertex identity: a glTF vertex carries one position and one uv, so when the rig has uvs per face
corner the vertices are split at uv seams (one glTF vertex per distinct (vertex, uv) pair) and
``vertex_map`` (SCALAR UNSIGNED_INT, one per glTF vertex) gives each glTF vertex's original
vertex within the part. The masks, vertex-map and polygon-id accessors are referenced only from
``extras``; the Khronos validator lists them as "may be unused" (an info, not an error).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ...animation.curves import Animation
from ...errors import BlendrigError
from ...evaluate import basis, expand_weights, expanded_names
from ...geometry import vertex_normals
from ...rig import UNITS, Rig
from ...validate import json_values
from .container import write_glb, write_gltf_json
from .checks import FLOAT32_MAX, check_float32
from .keys import KEY_TOL, linear_keys
from .builder import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, UINT, USHORT, _COMPONENT, _TYPE, _bounds, _Builder  # noqa: F401
from .seams import split_at_seams, weld, welded_normal_deltas  # noqa: F401

__all__ = ["write_gltf", "animation_samples", "check_float32", "FORMAT_VERSION", "KEY_TOL", "FLOAT32_MAX"]

FORMAT_VERSION = 1
SPARSE_CHOICES = ("auto", True, False)
def json_safe(value: Any, what: str) -> Any:
    """``value`` as plain JSON for the file (:func:`blendrig.validate.json_values`; NaN/inf
    refused: glTF JSON cannot hold them)."""
    return json_values(value, what)


# --------------------------------------------------------------------------- geometry helpers
def target_normals(neutral: np.ndarray, deltas: np.ndarray, faces: np.ndarray, *, chunk: int = 32):
    """Unit vertex normals of the neutral (V,3) and NORMAL deltas (n,V,3) of the shapes b0 + d.

    Vertices that coincide in the neutral *and* in every delta (copies made at uv seams) are
    welded first (:func:`weld`), so the normals are smooth across seams. A vertex on no face (or
    on degenerate faces only) gets the neutral normal (0, 0, 1) and a zero delta, which keeps the
    base NORMAL accessor unit length as the glTF spec requires.
    """
    first, inverse = weld(neutral, deltas)
    wf = inverse[faces]
    p0 = neutral[first]
    n0 = vertex_normals(p0, wf)
    empty0 = ~np.any(n0 != 0, axis=1)
    n0[empty0] = (0.0, 0.0, 1.0)
    nd = welded_normal_deltas(p0, deltas, first, wf, n0, chunk=chunk)
    return n0[inverse], nd[:, inverse]


# --------------------------------------------------------------------------- animation
def animation_samples(rig: Rig, animation: Animation, *, tol: float = KEY_TOL):
    """glTF sampler data for a weights channel over all morph targets of ``rig``.

    Returns ``(times (T',) float32, outputs (T'*K_all,) or (3*T'*K_all,) float32,
    interpolation)``. The outputs are the derived weights (:func:`blendrig.evaluate.
    expand_weights`), so a plain player shows in-betweens and combinations; muted targets get
    weight 0 (a plain player must not show them); extra channels are not written.

    A player interpolates every morph-target weight linearly between keys, but a derived weight
    is not linear in time between two slider keys. So when the rig has in-betweens or
    combination shapes, keys are added (T' ≥ T; the animation's own keys are all kept):

    * **in-betweens** — a key wherever a slider crosses an interior knot of its in-between
      schedule (:func:`blendrig.evaluate.inbetween_knots`): between keys every in-between
      weight is then linear, and the player's interpolation is **exact**;
    * **min combinations** — a key wherever two members cross: **exact** likewise;
    * **product combinations** — a product of k linear slider segments is a polynomial of
      degree k, never exactly linear. Each key interval is split into n equal parts with
      ``max|f''| / 8 / n² ≤ tol``, where ``|f''| ≤ Σ_{i≠j} |Δ_i| |Δ_j| Π_{m≠i,j} max|w_m|``
      (Δ the members' changes over the interval; for two members the error is exactly
      ``|Δ_a Δ_b| / 4 / n²``). The interpolated product is then within ``tol`` of the true one
      at every time (exact at the keys), up to ``MAX_SPLIT`` parts per interval;
    * **cubic-spline curves** on such a rig are written LINEAR (glTF cannot apply a cubic to the
      sliders and then derive): each interval is first split until the linear interpolation of
      every slider's Hermite cubic is within ``tol`` (``max|p''| / 8 / n²``), then the rules
      above apply to that piecewise-linear curve (in-between weights then within ``tol`` times
      the steepest slope of their schedule).

    STEP curves are exact at any key count; CUBICSPLINE is kept (tangents muted like the
    weights) when the rig has no in-betweens or combinations; LINEAR curves of such a rig are
    written at their own keys.

    Parameters
    ----------
    rig : Rig
    animation : Animation
        Curves named after (some of) the rig's targets.
    tol : float
        The interpolation error allowed where exactness is impossible (weight units, > 0).
    """
    if not isinstance(animation, Animation):
        raise BlendrigError(f"animation must be an Animation; got {type(animation).__name__}")
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        tol = float("nan")
    if not (tol > 0 and np.isfinite(tol)):
        raise BlendrigError(f"tol must be a positive number (weight units); got {tol!r}")
    unknown = [n for n in animation.names if n not in rig.names]
    if unknown:
        raise BlendrigError(f"animation names {unknown[:5]} are not targets of the rig ({rig.K} targets)")
    t = animation.times
    if t.size > 1 and np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise BlendrigError(f"glTF needs strictly increasing key times; times[{bad}]={t[bad]} repeats the key before it (resample the animation first)")
    if t[0] < 0:
        raise BlendrigError(f"glTF key times must be >= 0; animation starts at {t[0]}")
    sel = animation.select(rig.names)
    interp = animation.interpolation
    extra = bool(rig.inbetweens or rig.combinations or rig.correctives)
    if interp == "cubicspline" and (extra or animation.T < 2):
        interp = "linear"
    weights = sel.weights
    if interp == "linear" and extra and animation.T >= 2:
        t, weights = linear_keys(rig, sel, tol)
    values = expand_weights(rig, weights)
    if interp == "cubicspline":
        keep = ~rig.muted
        parts = np.stack([sel.in_tangents * keep, values, sel.out_tangents * keep], axis=1)  # (T, 3, K)
        out = parts.reshape(-1)
    else:
        out = values.reshape(-1)
    return t.astype(np.float32), out.astype(np.float32), interp.upper()


# --------------------------------------------------------------------------- the writer
def _extras(part_rig: Rig, part_name: str, b: _Builder, vertex_map, units) -> dict:
    K = part_rig.K
    nb = len(part_rig.inbetweens)
    default = (part_rig.limits[:, 0] == 0) & (part_rig.limits[:, 1] == 1)
    masks = {}
    for name, m in zip(part_rig.names, part_rig.masks):
        if m is not None:
            masks[name] = b.accessor(m[vertex_map].astype(np.float32))
    ex = {
        "format_version": FORMAT_VERSION,
        "part": part_name,
        "targets": list(part_rig.names),
        "inbetweens": [{"target": x.target, "weight": float(x.weight), "index": K + j} for j, x in enumerate(part_rig.inbetweens)],
        "combinations": [{"members": list(c.members), "method": c.method, "index": K + nb + j} for j, c in enumerate(part_rig.combinations)],
        "limits": {n: [float(lo), float(hi)] for n, (lo, hi), d in zip(part_rig.names, part_rig.limits, default) if not d},
        "muted": [n for n, m in zip(part_rig.names, part_rig.muted) if m],
        "masks": masks,
        "units": units,
        "file_units": "m",
        "vertex_map": b.accessor(vertex_map.astype(np.uint32)),
        "source_vertices": part_rig.V,
        "metadata": json_safe(part_rig.metadata_document(), "rig.metadata"),
    }
    if part_rig.polygon_ids is not None and part_rig.M:
        ex["polygon_ids"] = b.accessor(part_rig.polygon_ids.astype(np.uint32))
    _corrective_extras(part_rig, ex)
    return ex


def _corrective_extras(rig: Rig, ex: dict, at: dict | None = None) -> None:
    """The combinations' in-betweens and the pose correctives into the extras (module doc);
    ``at``: each term's morph-target index by name (default the expanded_names order)."""
    at = {n: i for i, n in enumerate(expanded_names(rig))} if at is None else at
    for entry, c in zip(ex["combinations"], rig.combinations):
        if c.inbetweens:
            entry["inbetweens"] = [{"weight": float(w), "index": at[c.inbetween_name(w)]} for w, _ in c.inbetweens]
    if rig.correctives:
        ex["correctives"] = [
            {"name": pc.name, "drivers": list(pc.drivers), "poses": [[float(v) for v in p] for p in pc.poses],
             "kernel": pc.kernel, "width": float(pc.width), "polynomial": pc.polynomial,
             "terms": [{"pose": int(p), "index": at[n]} for p, n in zip(pc.sculpted, pc.term_names())]}
            for pc in rig.correctives]


def _write_part(part_rig: Rig, b: _Builder, *, sparse, normals: bool, units) -> dict:
    """Append one part's mesh (one primitive) to the builder's document; return the mesh."""
    V = part_rig.V
    vmap, faces, uvs = split_at_seams(part_rig.faces, part_rig.uvs, V)
    names = expanded_names(part_rig)
    D = basis(part_rig)[1:].reshape(len(names), V, 3)  # masked deltas, as evaluate uses them
    attrs = {"POSITION": b.accessor(part_rig.neutral[vmap].astype(np.float32), target=ARRAY_BUFFER, bounds=True)}
    if normals:
        n0, nd = target_normals(part_rig.neutral, D, part_rig.faces)
        attrs["NORMAL"] = b.accessor(n0[vmap].astype(np.float32), target=ARRAY_BUFFER)
    if uvs is not None:
        # glTF's uv origin is the top-left corner; blendrig keeps OBJ's bottom-left (v up).
        attrs["TEXCOORD_0"] = b.accessor(np.column_stack([uvs[:, 0], 1.0 - uvs[:, 1]]).astype(np.float32), target=ARRAY_BUFFER)
    prim: dict[str, Any] = {"attributes": attrs, "mode": 4}
    if part_rig.M:
        itype = np.uint16 if vmap.size < 65535 else np.uint32  # 65535 is the USHORT restart value
        prim["indices"] = b.accessor(faces.reshape(-1).astype(itype), target=ELEMENT_ARRAY_BUFFER)
    else:
        prim["mode"] = 0  # a part without faces is a point cloud
    if names:
        targets = []
        for i in range(len(names)):
            t = {"POSITION": b.morph(D[i][vmap], sparse=sparse, bounds=True)}
            if normals:
                t["NORMAL"] = b.morph(nd[i][vmap], sparse=sparse, bounds=False)
            targets.append(t)
        prim["targets"] = targets
    mesh: dict[str, Any] = {"name": part_rig.parts[0].name, "primitives": [prim]}
    if names:
        mesh["weights"] = [float(w) for w in expand_weights(part_rig, part_rig.default_weights)]
    mesh["extras"] = {"targetNames": list(names), "blendrig": _extras(part_rig, part_rig.parts[0].name, b, vmap, units)}
    return mesh


def write_gltf(rig: Rig, path, *, animation: Animation | None = None, sparse="auto",
               normals: bool = True, name: str | None = None, key_tol: float = KEY_TOL) -> Path:
    """Write ``rig`` as a .glb (binary) or .gltf (JSON with an embedded data-URI buffer).

    Parameters
    ----------
    rig : Rig
        Any rig; each part becomes one mesh and one node (no node transform). glTF is defined in
        metres: a rig in cm or mm is scaled to metres on write (its units are recorded in the
        extras, and :func:`blendrig.io.gltf.read.read_gltf` gives the rig back in them); a rig of
        unknown units is written as it is, as metres. A finite value beyond float32 is refused
        (:func:`check_float32`) before anything is written.
    path : str or Path
        Ends in ``.glb`` or ``.gltf``. Written atomically: a failed write leaves an existing
        file as it was.
    animation : Animation, optional
        Weight curves whose names are (a subset of) the rig's targets; written as one glTF
        animation with a "weights" channel per part node. The outputs are the derived weights
        over all morph targets (in-betweens and combinations included), with keys added so a
        player's linear interpolation shows what :func:`blendrig.evaluate` computes between
        keys (:func:`animation_samples`). STEP is written as given; CUBICSPLINE is kept when
        the rig has no in-betweens or combinations, else written LINEAR. Muted targets are
        written with weight 0. Extra channels (head/eye rotations) are not written. A hybrid
        rig's driven joints (``rig.skin``: a glTF skin, :mod:`blendrig.io.gltf.skin`) get
        rotation channels at the same keys.
    sparse : "auto", True or False
        Morph-target accessors are sparse when that takes fewer bytes ("auto"), always, or never.
    normals : bool
        Write NORMAL (vertex normals of the neutral) and NORMAL deltas recomputed from the target
        shapes (normals of b0 + d minus normals of b0).
    name : str, optional
        Scene name (default "blendrig").
    key_tol : float
        Where linear keys cannot be exact (product combinations, cubic curves on a rig with
        in-betweens or combinations), the error they may leave between keys (weight units).

    Returns
    -------
    Path
        The path written.

    Examples
    --------
    >>> write_gltf(rig, "face.glb", animation=anim)   # doctest: +SKIP
    """
    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a Rig; got {type(rig).__name__}")
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".glb", ".gltf"):
        raise BlendrigError(f"{p}: write_gltf needs a .glb or .gltf path; got suffix {p.suffix or '(none)'!r}")
    if sparse not in SPARSE_CHOICES:
        raise BlendrigError(f"sparse must be 'auto', True or False; got {sparse!r}")
    if name is not None and not isinstance(name, str):
        raise BlendrigError(f"name must be a str; got {type(name).__name__}")
    units = rig.units
    if units in UNITS and units != "m":
        rig = rig.in_units("m")  # glTF is in metres
    check_float32(rig)
    if animation is not None:
        check_float32(animation)
    doc: dict[str, Any] = {"asset": {"version": "2.0", "generator": "blendrig"}}
    blob = bytearray()
    b = _Builder(doc, blob)
    meshes, nodes = [], []
    for i, part in enumerate(rig.parts):
        meshes.append(_write_part(rig.part(part.name), b, sparse=sparse, normals=bool(normals), units=units))
        nodes.append({"name": part.name, "mesh": i})
    doc["meshes"], doc["nodes"] = meshes, nodes
    doc["scenes"] = [{"name": name or "blendrig", "nodes": list(range(len(nodes)))}]
    doc["scene"] = 0
    if animation is not None and rig.K:
        times, out, interp = animation_samples(rig, animation, tol=key_tol)
        t_acc = b.accessor(times, bounds=True)
        o_acc = b.accessor(out)
        doc["animations"] = [{
            "name": "blendrig weights",
            "samplers": [{"input": t_acc, "output": o_acc, "interpolation": interp} for _ in nodes],
            "channels": [{"sampler": i, "target": {"node": i, "path": "weights"}} for i in range(len(nodes))],
        }]
    if rig.skin is not None:  # a hybrid rig: its driven joints as a glTF skin (.gltf_skin), after
        # the part nodes (the weights channels above index those); a take turns them too
        from .skin import write_joint_channels, write_skin

        doc["scenes"][0]["nodes"] += write_skin(doc, b, rig, list(range(len(meshes))))
        if animation is not None and rig.K:
            write_joint_channels(doc, b, doc["animations"][0], rig, animation, times, t_acc)
    if blob:
        doc["buffers"] = [{"byteLength": len(blob)}]
    (write_glb if suffix == ".glb" else write_gltf_json)(p, doc, bytes(blob))
    return p
