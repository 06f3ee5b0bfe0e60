"""Headless rendering of frames, grids, comparisons and error heat maps to PNG.

No display and no GPU: a z-buffer triangle rasterizer written with numba (:mod:`.raster`) draws
each frame at 2x the requested size and box-filters it down (anti-aliasing). :mod:`.camera`
frames a mesh; :mod:`.image` renders one mesh (:func:`render_image`) and writes PNGs;
:mod:`.compose` lays out annotated sheets (grids, comparisons with heat maps and colour bars,
a rig's targets); :mod:`.scene` draws a whole glTF scene (every mesh, textures, skeleton) with
the textured rasterizer of :mod:`.textured`. The modules import one way: camera ← image ←
compose ← scene, and the two shaders (:mod:`.raster`, :mod:`.textured`) over the one z-buffer and
pixel kernels of :mod:`._kernels`.

>>> from blendrig.render import Camera, render_image, save_png      # doctest: +SKIP
>>> cam = Camera.fit(frames, view="front")           # one framing for a whole performance
>>> save_png(render_image(frames[0], rig.faces, camera=cam), "f0.png")
"""

from .camera import PROJECTIONS, VIEWS, Camera
from .compose import render_comparison, render_frame, render_grid, render_rig
from .image import render_image, save_image, save_png
from .scene import render_scene

__all__ = ["Camera", "render_image", "render_frame", "render_grid", "render_comparison",
           "render_rig", "render_scene", "save_png", "save_image", "VIEWS", "PROJECTIONS"]
