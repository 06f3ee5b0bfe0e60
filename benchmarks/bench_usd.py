"""USD (issue 18): the ICT rig (26,719 vertices, 52,220 triangles, 57 targets) written and read
as ``.usdc``, as users call it (``blendrig.io.usd.write_usd`` / ``read_usd``, what
``blendrig.save`` / ``load`` call for a .usd* path), against the goal of 2 s each.

1. Write and read: the first call in this fresh process (``usd-core`` imported by it) and the
   median of 3 after, for sparse offsets (the default, "auto") and dense ones; blendrig's own
   rig .npz and .glb in the same run as the baselines, ratios printed.
2. Sizes: sparse against dense ``.usdc`` (and ``.usda``), beside the .npz and .glb.
3. The Live Link take (4,030 frames) baked onto the rig: writing the rig with its SkelAnimation,
   and reading the animation back.

Prints tables and writes bench-results/usd.json.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import blendrig  # noqa: E402

GOAL_S = 2.0


def timed(fn) -> tuple[float, dict]:
    """The first call's seconds, then the median of 3 more."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    return first, C.median_time(fn, runs=3, warmup=0)


def main() -> None:
    from blendrig.io.usd import read_usd, read_usd_animation, write_usd

    rig = blendrig.load(C.SHARED / "ict-facekit" / "generic_neutral_mesh.obj", units="cm")
    d = Path(tempfile.mkdtemp(prefix="bench-usd-"))
    rows = []
    # ours first: the first write in this process pays for importing usd-core
    for label, path, kw in (("usdc sparse", d / "ict.usdc", {}),
                            ("usdc dense", d / "ict_dense.usdc", {"sparse": False})):
        w_first, w = timed(lambda: write_usd(rig, path, **kw))
        r_first, r = timed(lambda: read_usd(path))
        rows.append({"format": label, "write_first_s": w_first, "write_s": w["median"],
                     "read_first_s": r_first, "read_s": r["median"], "bytes": path.stat().st_size})
    write_usd(rig, d / "ict.usda")
    for label, path in (("npz (baseline)", d / "ict.npz"), ("glb (baseline)", d / "ict.glb")):
        w_first, w = timed(lambda: blendrig.save(rig, path))
        r_first, r = timed(lambda: blendrig.load(path))
        rows.append({"format": label, "write_first_s": w_first, "write_s": w["median"],
                     "read_first_s": r_first, "read_s": r["median"], "bytes": path.stat().st_size})
    by = {r["format"]: r for r in rows}
    ours, npz = by["usdc sparse"], by["npz (baseline)"]
    ratios = {"write_usdc_over_npz": ours["write_s"] / npz["write_s"],
              "read_usdc_over_npz": ours["read_s"] / npz["read_s"],
              "write_usdc_over_glb": ours["write_s"] / by["glb (baseline)"]["write_s"],
              "read_usdc_over_glb": ours["read_s"] / by["glb (baseline)"]["read_s"],
              "sparse_over_dense_bytes": ours["bytes"] / by["usdc dense"]["bytes"]}
    sizes = {"usdc_sparse": ours["bytes"], "usdc_dense": by["usdc dense"]["bytes"],
             "usda_sparse": (d / "ict.usda").stat().st_size}

    from blendrig.animation.mapping import map_to_rig

    take = blendrig.load_weights(C.SHARED / "livelinkface" / "alex_rom_3.csv")
    curves = map_to_rig(take, rig)
    anim = blendrig.Animation(curves.times, curves.weights, curves.names)
    bake = d / "ict_take.usdc"
    b_first, b = timed(lambda: write_usd(rig, bake, animation=anim))
    a_first, a = timed(lambda: read_usd_animation(bake))
    back = read_usd_animation(bake)
    bake_row = {"frames": take.T, "write_first_s": b_first, "write_s": b["median"], "read_anim_first_s": a_first,
                "read_anim_s": a["median"], "bytes": bake.stat().st_size,
                "max_weight_error": float(np.abs(back.weights - curves.weights).max())}

    C.print_table(rows, [("format", "format", "s"), ("write_first_s", "write 1st s", ".3f"),
                         ("write_s", "write s", ".3f"), ("read_first_s", "read 1st s", ".3f"),
                         ("read_s", "read s", ".3f"), ("bytes", "bytes", ",d")],
                  title=f"ICT rig ({rig.V} vertices, {rig.K} targets); goal {GOAL_S} s each")
    print("ratios: " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()))
    ok = max(ours["write_first_s"], ours["read_first_s"], ours["write_s"], ours["read_s"]) < GOAL_S
    print(f"goal (.usdc write and read under {GOAL_S} s, first call included): {'met' if ok else 'NOT met'}; "
          f"sparse {sizes['usdc_sparse']:,} bytes vs dense {sizes['usdc_dense']:,}")
    C.print_table([bake_row], [("frames", "frames", "d"), ("write_first_s", "write 1st s", ".3f"),
                               ("write_s", "write s", ".3f"), ("read_anim_s", "read anim s", ".3f"),
                               ("bytes", "bytes", ",d"), ("max_weight_error", "max |dw|", ".1e")],
                  title="ICT rig + Live Link take as one .usdc")
    out = C.write_json("usd", {"machine": C.machine_info(), "rig": {"V": rig.V, "M": rig.M, "K": rig.K},
                               "goal_s": GOAL_S, "goal_met": ok, "rows": rows, "ratios": ratios,
                               "sizes": sizes, "bake": bake_row})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
