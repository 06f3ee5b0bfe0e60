"""Rigs and weight animations as USD (``.usda`` text, ``.usdc`` binary, ``.usdz`` package), through
UsdSkel blend shapes; needs ``usd-core`` (the ``[usd]`` extra).

Layout written (:mod:`blendrig.io.usd.write`; the reader, :mod:`blendrig.io.usd.read`, also takes
files from other tools)::

    /Rig                  SkelRoot (default prim); customData["blendrig"]["json"]: the rig's facts
      /Skel               Skeleton (one joint "root", or the joints a USD source had);
                          skel:animationSource -> Anim when an animation is written
        /Anim             SkelAnimation: blendShapes (the channels), blendShapeWeights samples
      /<part>             Mesh per Part (SkelBindingAPI): points, polygons, st (faceVarying),
                          skel:blendShapes + skel:blendShapeTargets; customData["blendrig"]: masks
        /<channel>        BlendShape: offsets, pointIndices (sparse, when smaller),
                          inbetweens:ib<j> (weight)

Channels are the rig's targets, then one per combination shape (``a*b``), whose weight the
animation carries as the product (or min) of its members' — so any UsdSkel player shows what
:func:`blendrig.evaluate` computes; in-betweens are UsdSkel's own (piecewise linear in the
target's weight, as in blendrig). Offsets are the *masked* deltas; the masks (customData) divide
them out again on read. Stage metadata: ``upAxis`` (Y, or Z on request: positions rotated),
``metersPerUnit`` (from the rig's units; a rig of unknown units is written as metres and read
back with unknown units), ``timeCodesPerSecond`` (the animation's key rate).

What USD has no place for — combinations, limits, mute flags, default weights, masks, polygon
flags, the rig's metadata — lies in ``customData`` under ``blendrig``, as one JSON string (USD
dictionaries cannot hold lists of dictionaries) and float arrays (masks).

A whole glTF scene (every mesh, materials and textures, skeleton and skin weights, a take with
joint motion) is written by :func:`blendrig.io.usd.scene.write_usd_scene` in the same layout.
"""

from __future__ import annotations

from pathlib import Path

from ...errors import MissingDependencyError
from .base import FORMAT_VERSION, SUFFIXES, Z_UP, check_suffix, diagnostics, export_stage, guard, open_stage, pxr  # noqa: F401

__all__ = ["read_usd", "write_usd", "read_usd_animation", "write_usd_animation", "check_usd",
           "SUFFIXES", "FORMAT_VERSION"]


def read_usd(path, *, mesh=None):
    """Read a rig from a USD stage: its Mesh prims and their UsdSkel blend shapes.

    Parameters
    ----------
    path : str or Path
        ``.usd``, ``.usda``, ``.usdc`` or ``.usdz``.
    mesh : str or list of str, optional
        The Mesh prims to read (prim names or paths); default every mesh that has blend shapes
        (every mesh when none has). Each becomes a Part sharing one set of weights.

    Returns
    -------
    Rig
        Positions in the stage's units (``metersPerUnit`` 1, 0.01, 0.001 give "m", "cm", "mm";
        another value is converted to metres), Y up (a Z-up stage is rotated). A file written by
        blendrig gives back the rig it was written from. A skinned mesh is read in its bind pose
        (a warning says so); its skeleton (joints and transforms) is kept in
        ``rig.metadata["usd_skeleton"]`` and written again by :func:`write_usd`.

    Raises
    ------
    FormatError
        Unreadable files, a stage without meshes, blend shapes that do not fit their mesh
        (point indices out of range, offsets of another size), malformed values.
    """
    from .. import _as_path
    from .read import rig_from_stage

    p = _as_path(path, "path")
    with diagnostics(p):
        stage = open_stage(p)
        with guard(p):
            return rig_from_stage(stage, p, mesh)


def write_usd(rig, path, *, animation=None, sparse="auto", normals: bool = False, up_axis: str = "Y",
              fps: float | None = None, key_tol: float | None = None) -> Path:
    """Write ``rig`` (and optionally a weight animation) as a USD stage (layout: module docstring).

    Parameters
    ----------
    rig : Rig
    path : str or Path
        ``.usda``, ``.usdc``, ``.usd`` (binary) or ``.usdz``. Written atomically.
    animation : Animation, optional
        Curves named after (some of) the rig's targets, written as the SkelAnimation bound to the
        skeleton (muted targets at weight 0; combination channels derived, with keys added where
        a product is not linear between keys, within ``key_tol``; cubic-spline curves written as
        linear keys within ``key_tol``). Extra channels (head/eye rotations) become custom
        attributes ``blendrig:channel:<name>``.
    sparse : "auto", True or False
        ``pointIndices`` + the moved points' offsets when that is smaller ("auto"), always, or
        never (dense offsets for every point).
    normals : bool
        Also write vertex normals of the neutral and ``normalOffsets`` of each shape.
    up_axis : "Y" or "Z"
        blendrig's rigs are Y up; "Z" rotates positions (x, y, z) -> (x, -z, y) and says Z.
    fps : float, optional
        ``timeCodesPerSecond``; default the animation's key rate when its keys fall on whole
        frames of it (or of a standard rate), else the nearest standard rate.
    key_tol : float, optional
        Interpolation error allowed for product combinations and cubic curves (weight units;
        default :data:`blendrig.io.gltf.keys.KEY_TOL`).
    """
    from .. import _as_path
    from .write import stage_of_rig

    p = _as_path(path, "path")
    check_suffix(p, "path")
    with diagnostics(p):
        stage = stage_of_rig(rig, animation=animation, sparse=sparse, normals=normals,
                             up_axis=up_axis, fps=fps, key_tol=key_tol)
        return export_stage(stage, p)


def read_usd_animation(path, *, prim: str | None = None, fps: float | None = None):
    """Read blend-shape weight curves (a SkelAnimation's ``blendShapeWeights``) as an Animation.

    Parameters
    ----------
    prim : str, optional
        The SkelAnimation's path; default the animation source of the first skeleton a mesh is
        bound to, else the first SkelAnimation with blend shapes.
    fps : float, optional
        Time codes per second, overriding the stage's ``timeCodesPerSecond``.

    Returns
    -------
    Animation
        Times in seconds (time code / rate), weights (T, K) over the channels (combination
        channels a blendrig file marks as derived are left out), extra channels from
        ``blendrig:channel:*`` attributes.
    """
    from .. import _as_path
    from .anim import animation_from_stage

    p = _as_path(path, "path")
    with diagnostics(p):
        stage = open_stage(p)
        with guard(p):
            return animation_from_stage(stage, p, prim, fps)


def write_usd_animation(animation, path, *, fps: float | None = None) -> Path:
    """Write weight curves alone as a stage holding one SkelAnimation ``/Anim`` (the default
    prim), to be referenced onto a rig with the same channel names. Step curves are written at
    their keys (recorded as step for blendrig's reader), cubic ones resampled to linear keys at
    ``fps``. ``fps``: as for :func:`write_usd`."""
    from .. import _as_path
    from .anim import stage_of_animation

    p = _as_path(path, "path")
    check_suffix(p, "path")
    with diagnostics(p):
        return export_stage(stage_of_animation(animation, fps), p)


def check_usd(path) -> list[str]:
    """The problems usd-core's own validators (every registered UsdValidation validator, the
    successor of ``usdchecker``'s compliance checker, which this wheel does not ship) find in a
    stage: ``"<error name>: <message>"`` lines for errors, empty when there are none."""
    from .. import _as_path

    p = _as_path(path, "path")
    try:
        from pxr import UsdValidation
    except ImportError:
        raise MissingDependencyError("usd-core", "usd") from None
    with diagnostics(p):
        stage = open_stage(p)
        validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
        errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors
            if e.GetType() == UsdValidation.ValidationErrorType.Error]
