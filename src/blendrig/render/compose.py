"""Annotated images for :mod:`blendrig.render`: grids, comparisons, rig sheets (import them
from ``blendrig.render``).

Tiles with titles and colour bars are laid out with matplotlib's ``Figure`` on an Agg canvas, never pyplot: nothing global is touched, so calls do
not leak state into each other or into a user's own plots. Tiles are pasted pixel-exactly with
``figimage``; only the text and the colour bars are drawn by matplotlib.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import BlendrigError, ShapeError
from ..validate import as_array
from .camera import Camera
from .image import _check_colors, _check_size, _lut, _rgb, _value_range, render_image, save_png

__all__ = ["ColorBar", "compose", "layout", "render_grid", "render_frame", "render_comparison", "render_rig"]

DPI = 100
FONT_PX = 13
COLORBAR_W = 96  # bar, ticks, tick labels and the rotated label


@dataclass(frozen=True)
class ColorBar:
    """A vertical colour bar beside tile rows ``rows[0] <= r < rows[1]``."""

    rows: tuple[int, int]
    vmin: float
    vmax: float
    cmap: str
    label: str | None = None


@dataclass(frozen=True)
class Layout:
    width: int
    height: int
    tile_w: int
    tile_h: int
    title_h: int
    pad: int
    ncols: int
    nrows: int

    def tile_origin(self, r: int, c: int) -> tuple[int, int]:
        """(x, y) of the top-left pixel of tile (r, c), y counted from the top."""
        return self.pad + c * (self.tile_w + self.pad), self.pad + r * (self.tile_h + self.title_h + self.pad)


def layout(n: int, ncols: int, tile_w: int, tile_h: int, *, titles: bool, colorbar: bool, pad: int) -> Layout:
    """Pixel layout: tiles row-major, each with a title band of ``title_h`` under it."""
    nrows = -(-n // ncols)
    title_h = int(round(FONT_PX * 1.7)) if titles else 0
    width = pad + ncols * (tile_w + pad) + (COLORBAR_W if colorbar else 0)
    height = pad + nrows * (tile_h + title_h + pad)
    return Layout(width, height, tile_w, tile_h, title_h, pad, ncols, nrows)


def compose(
    tiles: Sequence[np.ndarray | None],
    ncols: int,
    *,
    titles: Sequence[str | None] | None = None,
    colorbars: Sequence[ColorBar] = (),
    background: np.ndarray,
    pad: int = 4,
) -> np.ndarray:
    """Tiles (all the same (h, w, 3) uint8 size; None leaves a blank cell) -> (H, W, 3) uint8."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    shape = next(t.shape for t in tiles if t is not None)
    th, tw = shape[:2]
    has_titles = titles is not None and any(t for t in titles)
    L = layout(len(tiles), ncols, tw, th, titles=has_titles, colorbar=bool(colorbars), pad=pad)
    fig = Figure(figsize=(L.width / DPI, L.height / DPI), dpi=DPI, facecolor=tuple(background))
    FigureCanvasAgg(fig)
    ink = "black" if float(np.dot(background, (0.299, 0.587, 0.114))) > 0.5 else "white"
    pt = FONT_PX * 72.0 / DPI
    for i, tile in enumerate(tiles):
        r, c = divmod(i, ncols)
        x, y = L.tile_origin(r, c)
        if tile is not None:
            fig.figimage(tile, xo=x, yo=L.height - y - th, origin="upper")
        if has_titles and titles[i]:
            fig.text((x + tw / 2) / L.width, 1 - (y + th + L.title_h / 2) / L.height, titles[i],
                     ha="center", va="center", fontsize=pt, color=ink, clip_on=False)
    for cb in colorbars:
        top = L.tile_origin(cb.rows[0], 0)[1] + FONT_PX // 2
        bottom = L.tile_origin(cb.rows[1] - 1, 0)[1] + th - FONT_PX // 2
        x0 = pad + ncols * (tw + pad) + 4
        bar_h = max(bottom - top, 8)
        cax = fig.add_axes((x0 / L.width, 1 - (top + bar_h) / L.height, 14 / L.width, bar_h / L.height))
        sm = ScalarMappable(norm=Normalize(cb.vmin, cb.vmax), cmap=matplotlib.colormaps[cb.cmap])
        bar = fig.colorbar(sm, cax=cax, orientation="vertical")
        bar.ax.tick_params(labelsize=pt * 0.9, colors=ink, length=3)
        bar.outline.set_edgecolor(ink)
        if cb.label:
            bar.set_label(cb.label, fontsize=pt, color=ink)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    out = np.empty((L.height, L.width, 3), dtype=np.uint8)
    out[:] = np.rint(np.asarray(background) * 255).astype(np.uint8)
    h, w = min(L.height, rgba.shape[0]), min(L.width, rgba.shape[1])  # guard against rounding
    out[:h, :w] = rgba[:h, :w, :3]
    return out


# ------------------------------------------------------------------ annotated images
def _frames_list(frames, name: str = "frames") -> list[np.ndarray]:
    if isinstance(frames, np.ndarray) or not isinstance(frames, (list, tuple)):
        arr = as_array(frames, name, (None, None, 3))
        out = list(arr)
    else:
        out = [as_array(fr, f"{name}[{i}]", (None, 3)) for i, fr in enumerate(frames)]
    if not out:
        raise ShapeError(f"{name} must hold at least one frame; got none")
    V = len(out[0])
    for i, fr in enumerate(out):
        if len(fr) != V:
            raise ShapeError(f"{name}[{i}] must have shape ({V}, 3) like {name}[0]; got {fr.shape}")
    return out


def _per_frame_colors(colors, T: int, V: int, name: str = "colors") -> list:
    """None, one (V,)/(V,3) array shared by all frames, (T,V)/(T,V,3), or a list of T entries."""
    if colors is None:
        return [None] * T
    if isinstance(colors, (list, tuple)):
        if len(colors) != T:
            raise ShapeError(f"{name} must have one entry per frame ({T}); got {len(colors)}")
        return [_check_colors(c, V, f"{name}[{i}]") for i, c in enumerate(colors)]
    a = np.asarray(colors)
    if a.shape in ((T, V), (T, V, 3)):
        return [_check_colors(c, V, f"{name}[{i}]") for i, c in enumerate(a)]
    if a.shape in ((V,), (V, 3)):
        shared = _check_colors(a, V, name)
        return [shared] * T
    raise ShapeError(f"{name} must have shape ({V},), ({V}, 3), ({T}, {V}) or ({T}, {V}, 3); got {a.shape}")


def _finish(image: np.ndarray, path) -> np.ndarray:
    if path is not None:
        save_png(image, path)
    return image


def render_grid(
    frames,
    faces,
    *,
    titles: Sequence[str] | None = None,
    ncols: int | None = None,
    camera: "Camera | None" = None,
    view: str = "front",
    colors=None,
    cmap: str = "magma",
    vmin: float | None = None,
    vmax: float | None = None,
    colorbar: bool | None = None,
    colorbar_label: str | None = None,
    tile_size: Sequence[int] = (256, 256),
    background=(1.0, 1.0, 1.0),
    pad: int = 4,
    path=None,
    **render_options,
) -> np.ndarray:
    """A contact sheet: frames in a grid, row-major, titles under the tiles.

    Parameters
    ----------
    frames : (T, V, 3) array or list of T (V, 3) arrays
    faces : (M, 3) int
    titles : T strings, optional
    ncols : int, optional
        Default ``ceil(sqrt(T))``.
    camera : Camera, optional
        Default: one camera fitted to all frames (``view`` preset), so motion shows as motion.
    colors : optional
        Shared (V,) or (V, 3), per frame (T, V) or (T, V, 3), or a list of T entries (None allowed).
        Scalars share one colour scale over all frames ([vmin, vmax], default their range).
    colorbar : bool, optional
        Default: shown when scalar colours are given.
    tile_size : (width, height) of one tile in pixels.
    pad : int
        Pixels around and between tiles. Tile (r, c) starts at x = pad + c (w + pad),
        y = pad + r (h + title band + pad); the title band is 22 px when titles are given.
    path : optional
        Also write the image there as PNG (atomically).
    render_options : passed to :func:`blendrig.render.render_image` (shading, base_color, ambient, specular).

    Returns
    -------
    (H, W, 3) uint8
    """
    fl = _frames_list(frames)
    T, V = len(fl), len(fl[0])
    if titles is not None and len(titles) != T:
        raise BlendrigError(f"titles must have one entry per frame ({T}); got {len(titles)}")
    if ncols is None:
        ncols = int(math.ceil(math.sqrt(T)))
    if not isinstance(ncols, (int, np.integer)) or ncols < 1:
        raise BlendrigError(f"ncols must be a positive integer; got {ncols!r}")
    ncols = min(int(ncols), T)
    if not isinstance(pad, (int, np.integer)) or pad < 0:
        raise BlendrigError(f"pad must be a non-negative integer; got {pad!r}")
    tw, th = _check_size(tile_size)
    cols = _per_frame_colors(colors, T, V)
    scalar = [c for c in cols if c is not None and c.ndim == 1]
    lo, hi = _value_range(scalar, vmin, vmax)
    if camera is None:
        camera = Camera.fit(np.concatenate(fl), view, aspect=tw / th)
    tiles = [
        render_image(fr, faces, camera=camera, colors=c, cmap=cmap, vmin=lo, vmax=hi,
                          size=(tw, th), background=background, **render_options)
        for fr, c in zip(fl, cols)
    ]
    show_bar = bool(scalar) if colorbar is None else bool(colorbar)
    if show_bar:
        _lut(cmap)  # a clear error for an unknown colour map
    bars = [ColorBar((0, -(-T // ncols)), lo, hi, cmap, colorbar_label)] if show_bar else []
    image = compose(tiles, ncols, titles=titles, colorbars=bars, background=_rgb(background, "background"), pad=pad)
    return _finish(image, path)


def render_frame(
    positions,
    faces,
    *,
    title: str | None = None,
    colorbar: bool | None = None,
    colorbar_label: str | None = None,
    size: Sequence[int] = (512, 512),
    path=None,
    **options,
) -> np.ndarray:
    """One frame, annotated: :func:`blendrig.render.render_image` plus an optional title under it and a colour
    bar (shown by default when ``colors`` are scalars); written to ``path`` as PNG when given.

    ``options`` go to :func:`blendrig.render.render_image` (camera, colors, cmap, vmin, vmax, shading, ...).
    Without a title and a colour bar the result is exactly ``render_image``'s.
    """
    colors = options.get("colors")
    scalar = colors is not None and np.ndim(colors) == 1
    show_bar = scalar if colorbar is None else bool(colorbar)
    if not title and not show_bar:
        return _finish(render_image(positions, faces, size=size, **options), path)
    return render_grid(
        [positions], faces, titles=[title] if title else None, ncols=1,
        colors=None if colors is None else [colors], colorbar=show_bar, colorbar_label=colorbar_label,
        tile_size=size, path=path, **{k: v for k, v in options.items() if k != "colors"},
    )


def render_comparison(
    frames,
    faces,
    titles: Sequence[str] | None = None,
    *,
    errors: Sequence | None = None,
    units: str | None = None,
    error_label: str = "error",
    cmap: str = "magma",
    vmax: float | None = None,
    camera: "Camera | None" = None,
    view: str = "front",
    tile_size: Sequence[int] = (256, 256),
    background=(1.0, 1.0, 1.0),
    pad: int = 4,
    path=None,
    **render_options,
) -> np.ndarray:
    """Frames side by side (say: target, template fit, personalized fit), one shared camera.

    With ``errors`` (one (V,) per-vertex error array per frame, or None for a frame without
    one, e.g. the reference), a second row shows each frame coloured by its error on one shared
    scale [0, vmax] (default the largest error) with a colour bar labelled
    ``"<error_label> (<units>)"``; each heat-map tile is titled with its RMSE and maximum
    (RMSE: the root of the mean squared per-vertex error, in ``units``).

    Returns (H, W, 3) uint8; also written to ``path`` as PNG when given.
    """
    fl = _frames_list(frames)
    T, V = len(fl), len(fl[0])
    if titles is not None and len(titles) != T:
        raise BlendrigError(f"titles must have one entry per frame ({T}); got {len(titles)}")
    tw, th = _check_size(tile_size)
    if camera is None:
        camera = Camera.fit(np.concatenate(fl), view, aspect=tw / th)
    opts = dict(camera=camera, size=(tw, th), background=background, **render_options)
    tiles = [render_image(fr, faces, **opts) for fr in fl]
    labels = list(titles) if titles is not None else [None] * T
    bars = []
    if errors is not None:
        if len(errors) != T:
            raise ShapeError(f"errors must have one entry per frame ({T}); got {len(errors)}")
        errs = [None if e is None else as_array(e, f"errors[{i}]", (V,)) for i, e in enumerate(errors)]
        present = [e for e in errs if e is not None]
        if not present:
            raise BlendrigError("errors must hold at least one (V,) array; all entries are None")
        lo = min(0.0, min(float(e.min()) for e in present))
        lo, hi = _value_range(present, lo, vmax)
        suffix = f" {units}" if units else ""
        for fr, e in zip(fl, errs):
            if e is None:
                tiles.append(None)
                labels.append(None)
                continue
            tiles.append(render_image(fr, faces, colors=e, cmap=cmap, vmin=lo, vmax=hi, **opts))
            rmse = float(np.sqrt(np.mean(e**2)))
            labels.append(f"rmse {rmse:.3g}, max {float(np.abs(e).max()):.3g}{suffix}")
        bars = [ColorBar((1, 2), lo, hi, cmap, f"{error_label} ({units})" if units else error_label)]
    has_titles = any(labels)
    image = compose(tiles, T, titles=labels if has_titles else None, colorbars=bars,
                    background=_rgb(background, "background"), pad=pad)
    return _finish(image, path)


def render_rig(
    rig,
    weights=None,
    frames_idx: Sequence[int] | None = None,
    *,
    max_frames: int = 12,
    titles: Sequence[str] | None = None,
    size: Sequence[int] | None = None,
    path=None,
    **options,
) -> np.ndarray:
    """Evaluate a rig and render a still or a contact sheet.

    Parameters
    ----------
    rig : Rig
    weights : (K,) or (T, K), optional
        None renders the rig's default weights (zeros: the neutral, when it has none); (K,) a
        still via :func:`render_frame`; (T, K) a sheet via :func:`render_grid`.
    frames_idx : ints, optional
        Which of the T frames to show; default all when T <= ``max_frames``, else
        ``max_frames`` evenly spaced from first to last. Titles default to "frame i".
    size : (width, height), optional
        Of the still (default 512 x 512) or of each sheet tile (default 256 x 256).
    options : passed on to :func:`render_frame` / :func:`render_grid` (camera, view, colors,
        shading, ncols, ...).
    """
    from ..evaluate import evaluate
    from ..rig import Rig

    if not isinstance(rig, Rig):
        raise BlendrigError(f"rig must be a blendrig.Rig; got {type(rig).__name__}")
    if weights is None:
        weights = rig.default_weights if rig.default_weights is not None else np.zeros(rig.K)
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 1:
        if frames_idx is not None:
            raise BlendrigError("frames_idx needs weights of shape (T, K); got a single frame (K,)")
        title = titles[0] if titles else None
        return render_frame(evaluate(rig, w), rig.faces, title=title, path=path, size=size or (512, 512), **options)
    if w.ndim != 2 or w.shape[1] != rig.K:
        raise ShapeError(f"weights must have shape (K,) or (T, K) with K={rig.K}; got {w.shape}")
    T = w.shape[0]
    if T == 0:
        raise ShapeError("weights must hold at least one frame; got shape (0, K)")
    if frames_idx is None:
        idx = np.arange(T) if T <= max_frames else np.unique(np.rint(np.linspace(0, T - 1, max_frames)).astype(int))
    else:
        idx = np.asarray(frames_idx)
        if idx.ndim != 1 or idx.size == 0 or idx.dtype.kind not in "iu":
            raise BlendrigError(f"frames_idx must be a non-empty list of integers; got {frames_idx!r}")
        if idx.min() < -T or idx.max() >= T:
            raise BlendrigError(f"frames_idx must lie in 0..{T - 1} for {T} frames; got {idx.tolist()}")
        idx = idx % T
    frames = evaluate(rig, w[idx])
    if titles is None:
        titles = [f"frame {int(i)}" for i in idx]
    return render_grid(frames, rig.faces, titles=titles, path=path, tile_size=size or (256, 256), **options)
