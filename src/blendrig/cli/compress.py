"""``blendrig compress RIG --method sparse|pca|blocks -o OUT``: a rig whose targets take less
memory, within a worst-vertex-error tolerance (paper 001 §7.10)."""

from __future__ import annotations

import argparse

from ._common import add_command, add_neutral_option, emit, existing_path, load_rig, output_path


def register(subparsers) -> None:
    p = add_command(
        subparsers, "compress", run,
        summary="compress a rig's targets (sparse, PCA or low-rank blocks) under an error tolerance",
        description="""
            Compresses the target deltas of RIG (paper 001 §7.10) so that no vertex of any
            target moves more than --tolerance from where it was: "sparse" keeps each target's
            vertices that move more than the tolerance, "pca" truncates the delta matrix to the
            smallest rank within it, "blocks" splits the vertices into spatial blocks and
            keeps each block's own low rank. The ratio is the dense float32 size over the
            compressed size (float32 values, int32 indices). OUT is the rig rebuilt from the
            compressed targets (.glb/.gltf: plain morph targets that any viewer plays, sparse
            accessors where they are smaller; or .npz / a folder); --factors FILE.npz also
            writes the compressed arrays themselves.
        """,
        examples=[
            "blendrig compress face.glb --method sparse --tolerance 0.01 -o small.glb --json",
            "blendrig compress face.npz --method pca --tolerance 0.1% -o pca.npz",
        ],
    )
    p.add_argument("rig", metavar="RIG", type=existing_path, help="the rig file or folder")
    add_neutral_option(p)
    p.add_argument("--method", choices=("sparse", "pca", "blocks"), default="sparse", help="the scheme")
    p.add_argument("-o", "--output", metavar="OUT", required=True, type=output_path,
                   help="the rebuilt rig (.glb, .gltf, .npz or a folder)")
    p.add_argument("--tolerance", default="0.1%", metavar="T",
                   help="worst vertex error allowed: rig units, or a percentage of the face size "
                        "(the neutral's bounding-box diagonal); default 0.1%%")
    p.add_argument("--rank", type=int, help="pca: a fixed rank instead of the tolerance's")
    p.add_argument("--block", type=int, default=256, help="blocks: the most vertices per block (default 256)")
    p.add_argument("--factors", metavar="FILE.npz", type=output_path, help="also write the compressed arrays")


def run(args: argparse.Namespace) -> dict:
    import numpy as np

    from ..analysis.compress import compress, parse_tolerance
    from ..errors import BlendrigError
    from ..io import save
    from ..io.npz import save_npz

    rig = load_rig(args.rig, args.neutral)
    if rig.K == 0:
        raise BlendrigError(f"{args.rig.name} has no targets to compress")
    tol = parse_tolerance(args.tolerance, rig, "--tolerance")
    if args.rank is not None and args.method != "pca":
        raise BlendrigError("--rank applies to --method pca only")
    c = compress(rig, args.method, tol, rank=args.rank, block=args.block)
    out = save(c.to_rig(rig), args.output)
    from ._common import face_size_note

    face_size_note(args, rig, out)
    if args.factors is not None:
        if args.factors.suffix.lower() != ".npz":
            raise BlendrigError(f"--factors must be a .npz file; got {args.factors.name}")
        save_npz(args.factors, {"kind": np.array("compressed_targets"), "method": np.array(c.method),
                                "names": np.array(rig.names), "shape": np.array(c.shape), **c.arrays()})
    size = out.stat().st_size if out.is_file() else None
    emit(args, f"{args.method}: ratio {c.ratio:.2f}:1, worst vertex error {c.max_error:.4g} "
               f"{rig.units or 'rig units'} (tolerance {tol:.4g})\nwrote {out}")
    return {"output": str(out), "method": c.method, "ratio": c.ratio, "max_error": c.max_error,
            "tolerance": tol, "nbytes": c.nbytes, "dense_nbytes": c.dense_nbytes, "file_bytes": size,
            "factors": None if args.factors is None else str(args.factors), "units": rig.units}


__all__ = ["register", "run"]
