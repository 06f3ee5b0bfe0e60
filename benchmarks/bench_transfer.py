"""Deformation transfer, registration and movement matching on the real data (issue 14).

1. Same topology: ICT's 53 listed expressions onto identity000 (26,719 vertices, 52,220
   triangles), as users call it (``transfer_rig``): the first call in this fresh process and the
   median of 3 after, against the goal of 2 s; the factorization and the time per target. The
   back-substitution beside SuperLU's own ``solve`` on the same factors (the baseline: the plain
   scipy sketch), ratio printed.
2. ICT against its own linear model on each identity (identity + generic delta), per target:
   RMS and max difference on the face (vertices 0..9408), relative to the target's largest
   motion; flipped triangles against the source's own.
3. Different topology: ICT onto MediaPipe's canonical face from the shipped markers:
   registration (timed separately) and its errors, then the transfer. 3b: the 53 expressions
   onto identity000's face (9,409 vertices) through the different-topology path (ICT's 68
   landmarks as marker pairs), against the same-topology result.
4. Movement matching on the Live Link take (4,030 frames x 52 channels) with jawOpen <= 0.35 and
   jawOpen <= 1 - 0.3 mouthSmileLeft, against per-frame clipping: seconds and derivative errors.

Prints tables and writes bench-results/transfer.json.
"""

from __future__ import annotations

import json
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import blendrig  # noqa: E402
from blendrig.io.obj import read_obj  # noqa: E402

FACE = 9409
GOAL_S = 2.0


def same_topology(rig, ident):
    from blendrig.transfer import transfer_rig
    from blendrig.transfer.gradients import PoissonSystem

    t0 = time.perf_counter()
    first = transfer_rig(rig, ident)
    t_first = time.perf_counter() - t0
    steady = C.median_time(lambda: transfer_rig(rig, ident), runs=3, warmup=0)
    res = transfer_rig(rig, ident)
    # the back-substitution: ours against SuperLU's solve, same factors, same right-hand sides
    system = PoissonSystem(ident, rig.faces)
    from blendrig.transfer.gradients import frame_inverses

    inv, _ = frame_inverses(rig.neutral, rig.faces)
    b = system.rhs_from_shapes(rig.neutral, np.asarray(rig.deltas), inv)[system.free]
    from scipy.sparse.linalg import splu

    lu = splu(system._L_ff, permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
    t_ours = C.median_time(lambda: system.back_substitute(b), runs=3)
    t_superlu = C.median_time(lambda: lu.solve(np.asfortranarray(b)), runs=3)
    err = float(np.abs(system.back_substitute(b) - lu.solve(np.asfortranarray(b))).max())
    return {"first_call_s": t_first, "steady_s": steady["median"], "steady_runs": steady["runs"],
            "factor_s": res.seconds_factor, "per_target_s": res.seconds_per_target,
            "targets": rig.K, "rhs_columns": int(b.shape[1]), "factor_nnz": system.factor_nnz,
            "back_substitution_ours_s": t_ours["median"], "back_substitution_superlu_s": t_superlu["median"],
            "superlu_over_ours": t_superlu["median"] / t_ours["median"], "back_substitution_max_diff": err,
            "flipped": sum(first.flipped_triangles.values()),
            "source_flipped": sum(first.source_flipped.values())}


def against_linear_model(rig, ict):
    from blendrig.transfer import transfer_rig

    rows = []
    size = np.linalg.norm(rig.deltas[:, :FACE], axis=-1).max(axis=1)
    for i in range(5):
        pos = read_obj(ict / "identities" / f"identity{i:03d}.obj")[0]
        res = transfer_rig(rig, pos)
        diff = np.linalg.norm(res.rig.deltas[:, :FACE] - rig.deltas[:, :FACE], axis=-1)
        rel_max = diff.max(axis=1) / size
        rel_rms = np.sqrt((diff ** 2).mean(axis=1)) / size
        worst = int(np.argmax(rel_max))
        new = {k: v - res.source_flipped[k] for k, v in res.flipped_triangles.items()}
        rows.append({"identity": i, "rms_rel_mean": float(rel_rms.mean()), "max_rel_median": float(np.median(rel_max)),
                     "max_rel_worst": float(rel_max[worst]), "worst_target": rig.names[worst],
                     "flipped": sum(res.flipped_triangles.values()), "source_flipped": sum(res.source_flipped.values()),
                     "most_extra_flips": max(new.values()), "per_target_max_rel": dict(zip(rig.names, rel_max.tolist()))})
    return rows


def other_topology(rig, shared):
    from blendrig.transfer import transfer_rig
    from blendrig.transfer.correspondence import read_markers
    from blendrig.transfer.register import correspond

    pos, faces, _, _ = read_obj(shared / "mediapipe-canonical" / "canonical_face_model.obj")
    markers = resources.files("blendrig") / "data" / "transfer" / "ict_to_mediapipe_markers.csv"
    pairs = read_markers(markers, rig.V, len(pos))
    t0 = time.perf_counter()
    corr, info = correspond(rig.neutral, rig.faces, pos, faces, pairs)
    t_reg = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = transfer_rig(rig, pos, faces=faces, correspondence=corr)
    t_tr = time.perf_counter() - t0
    return {"registration_s": t_reg, "transfer_s": t_tr, "factor_s": res.seconds_factor,
            "flipped": sum(res.flipped_triangles.values()), **info}


def other_path_on_an_identity(rig, ident, ict):
    """ICT onto identity000's face (vertices 0..9408, one piece) through the different-topology
    path (68 landmark pairs, registration, correspondence), against the same-topology transfer
    on those vertices (which needs no registration: the reference)."""
    from blendrig.transfer import transfer_rig
    from blendrig.transfer.register import correspond

    lm = np.array(json.loads((ict / "vertex_indices.json").read_text())["idx_to_landmark_verts"])
    face_faces = rig.faces[(rig.faces < FACE).all(axis=1)]
    pos = ident[:FACE]
    t0 = time.perf_counter()
    corr, info = correspond(rig.neutral, rig.faces, pos, face_faces, np.stack([lm, lm], axis=1))
    t_reg = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = transfer_rig(rig, pos, faces=face_faces, correspondence=corr)
    t_tr = time.perf_counter() - t0
    ref = transfer_rig(rig, ident).rig.deltas[:, :FACE]
    diff = np.linalg.norm(res.rig.deltas - ref, axis=-1)
    size = np.linalg.norm(ref, axis=-1).max(axis=1)
    return {"registration_s": t_reg, "transfer_s": t_tr, "factor_s": res.seconds_factor,
            "target_vertices": FACE, "target_triangles": int(len(face_faces)),
            "flipped": sum(res.flipped_triangles.values()),
            "rms_rel_mean": float((np.sqrt((diff ** 2).mean(axis=1)) / size).mean()),
            "max_rel_median": float(np.median(diff.max(axis=1) / size)), **info}


def movement(shared):
    from blendrig.transfer.movement import clip_frames, movement_match, parse_limit

    take = blendrig.load_weights(shared / "livelinkface" / "alex_rom_3.csv")
    W, names = np.asarray(take.weights), take.names
    lims = [parse_limit("jawOpen<=0.35", names), parse_limit("jawOpen<=1-0.3*mouthSmileLeft", names)]
    lo, hi = np.zeros(take.K), np.ones(take.K)
    t0 = time.perf_counter()
    res = movement_match(W, names, lo, hi, lims)
    t_first = time.perf_counter() - t0
    steady = C.median_time(lambda: movement_match(W, names, lo, hi, lims), runs=3, warmup=0)
    t_clip = C.median_time(lambda: clip_frames(W, names, lo, hi, lims), runs=3)
    j = names.index("jawOpen")
    jaw = lambda a: float(np.sqrt(np.mean((np.diff(a[:, j]) - np.diff(W[:, j])) ** 2)))  # noqa: E731
    s = names.index("mouthSmileLeft")
    over = float((res.weights[:, j] - np.minimum(0.35, 1 - 0.3 * res.weights[:, s])).max())
    return {"frames": int(W.shape[0]), "channels": int(W.shape[1]), "first_call_s": t_first,
            "steady_s": steady["median"], "clipping_s": t_clip["median"],
            "limited_frames": res.limited_frames, "derivative_error": res.derivative_error,
            "derivative_error_clipping": res.derivative_error_clipping,
            "jaw_derivative_error": jaw(res.weights), "jaw_derivative_error_clipping": jaw(res.clipped),
            "max_over_limit": over}


def main() -> None:
    ict = C.SHARED / "ict-facekit"
    full = blendrig.load(ict / "generic_neutral_mesh.obj", units="cm")
    listed = json.loads((ict / "vertex_indices.json").read_text())["expressions"]
    rig = full.without_targets([n for n in full.names if n not in listed])
    ident = read_obj(ict / "identities" / "identity000.obj")[0]
    same = same_topology(rig, ident)
    C.print_table([same], [("first_call_s", "first call s", ".2f"), ("steady_s", "steady s", ".2f"),
                           ("factor_s", "factor s", ".3f"), ("per_target_s", "per target s", ".4f"),
                           ("back_substitution_ours_s", "ours solve s", ".3f"),
                           ("back_substitution_superlu_s", "superlu solve s", ".3f"),
                           ("superlu_over_ours", "ratio", ".2f"), ("flipped", "flips", "d"),
                           ("source_flipped", "source flips", "d")],
                  f"1. ICT 53 expressions onto identity000 (goal {GOAL_S} s; steady/goal = "
                  f"{same['steady_s'] / GOAL_S:.2f})")
    ids = against_linear_model(rig, ict)
    C.print_table(ids, [("identity", "identity", "d"), ("rms_rel_mean", "RMS/motion", ".4f"),
                        ("max_rel_median", "max/motion (median)", ".3f"), ("max_rel_worst", "worst", ".3f"),
                        ("worst_target", "worst target", "s"), ("flipped", "flips", "d"),
                        ("source_flipped", "source flips", "d"), ("most_extra_flips", "most extra", "d")],
                  "2. against ICT's linear model (identity + generic delta), face vertices")
    other = other_topology(full, C.SHARED)
    C.print_table([other], [("registration_s", "registration s", ".2f"), ("transfer_s", "transfer s", ".2f"),
                            ("marker_rms_similarity", "marker RMS sim cm", ".3f"), ("marker_rms", "marker RMS cm", ".4f"),
                            ("surface_rms", "surface RMS cm", ".3f"), ("vertex_distance_mean", "vertex dist cm", ".3f"),
                            ("flipped", "flips", "d")], "3. ICT (57 targets) onto MediaPipe canonical (468 vertices)")
    path2 = other_path_on_an_identity(rig, ident, ict)
    C.print_table([path2], [("registration_s", "registration s", ".2f"), ("transfer_s", "transfer s", ".2f"),
                            ("factor_s", "factor s", ".3f"), ("marker_rms", "marker RMS cm", ".4f"),
                            ("surface_rms", "surface RMS cm", ".4f"), ("rms_rel_mean", "RMS/motion vs same-topology", ".4f"),
                            ("max_rel_median", "max/motion (median)", ".3f"), ("flipped", "flips", "d")],
                  "3b. ICT 53 expressions onto identity000's face through the different-topology path")
    mm = movement(C.SHARED)
    C.print_table([mm], [("steady_s", "matching s", ".3f"), ("first_call_s", "first s", ".3f"),
                         ("clipping_s", "clipping s", ".4f"), ("limited_frames", "limited frames", "d"),
                         ("derivative_error", "deriv err", ".5f"), ("derivative_error_clipping", "clip deriv err", ".5f"),
                         ("jaw_derivative_error", "jaw err", ".5f"), ("jaw_derivative_error_clipping", "jaw clip err", ".5f"),
                         ("max_over_limit", "max over", ".2g")], "4. movement matching, Live Link take")
    out = C.write_json("transfer", {"machine": C.machine_info(), "same_topology": same,
                                    "identities": ids, "other_topology": other,
                                    "other_path_on_identity": path2, "movement": mm})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
