"""The headless renderer: planted geometry with known pixels, layouts, errors, PNG writes."""

from __future__ import annotations

import math

import matplotlib
import numpy as np
import pytest
from PIL import Image

from blendrig.errors import BlendrigError, ShapeError
from blendrig.render import (
    Camera, render_comparison, render_frame, render_grid, render_image, render_rig, save_png,
)

WHITE = np.array([255, 255, 255])
# constant colour: no orientation-dependent light, no highlight, so a pixel shows its albedo exactly
UNLIT = dict(ambient=1.0, specular=0.0)
ORTHO = Camera(eye=(0, 0, 10), target=(0, 0, 0), projection="orthographic", height=1.0)


def quad(cx, cy, z, half):
    v = np.array([[cx - half, cy - half, z], [cx + half, cy - half, z], [cx + half, cy + half, z], [cx - half, cy + half, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def sphere(n=24):
    th, ph = np.meshgrid(np.linspace(0.05, np.pi - 0.05, n), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False), indexing="ij")
    v = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    f = []
    m = 2 * n
    for i in range(n - 1):
        for j in range(m):
            a, b, c, d = i * m + j, i * m + (j + 1) % m, (i + 1) * m + (j + 1) % m, (i + 1) * m + j
            f += [(a, b, c), (a, c, d)]
    return v, np.array(f)


def coverage(img):
    """Per-pixel fraction covered by a black shape on white (exact for a box-filtered edge)."""
    return 1.0 - img.astype(np.float64).mean(axis=2) / 255.0


# ------------------------------------------------------------------ rasterization
@pytest.mark.parametrize("near_first", [True, False])
def test_zbuffer_nearer_quad_wins_whatever_the_draw_order(near_first):
    near_v, near_f = quad(0, 0, 0.5, 0.4)
    far_v, far_f = quad(0, 0, -0.5, 0.9)
    parts = [(near_v, near_f, (1.0, 0, 0)), (far_v, far_f, (0, 0, 1.0))]
    if not near_first:
        parts = parts[::-1]
    v = np.concatenate([p[0] for p in parts])
    f = np.concatenate([parts[0][1], parts[1][1] + 4])
    rgb = np.concatenate([np.tile(p[2], (4, 1)) for p in parts])
    img = render_image(v, f, camera=ORTHO, colors=rgb, size=(100, 100), **UNLIT)
    assert (img[50, 50] == [255, 0, 0]).all()  # overlap: the near (red) quad
    assert (img[50, 12] == [0, 0, 255]).all()  # only the far quad reaches here
    assert (img[2, 2] == WHITE).all()  # outside both


def test_triangle_pixel_area_matches_projected_area_orthographic():
    tri = np.array([[-0.5, -0.5, 0], [0.6, -0.4, 0], [0.0, 0.7, 0]])
    area = 0.5 * abs(np.cross(tri[1] - tri[0], tri[2] - tri[0])[2])
    img = render_image(tri, [[0, 1, 2]], camera=ORTHO, size=(200, 200), base_color=(0, 0, 0), **UNLIT)
    pixel = (2.0 / 200) ** 2  # the view spans [-1, 1] in x and y
    assert coverage(img).sum() == pytest.approx(area / pixel, rel=0.02)


def test_triangle_pixel_area_matches_projected_area_perspective():
    D, fov, H = 5.0, 30.0, 200
    cam = Camera(eye=(0, 0, D), target=(0, 0, 0), fov=fov)
    tri = np.array([[-0.5, -0.5, 0], [0.6, -0.4, 0], [0.0, 0.7, 0]])
    area = 0.5 * abs(np.cross(tri[1] - tri[0], tri[2] - tri[0])[2])
    img = render_image(tri, [[0, 1, 2]], camera=cam, size=(H, H), base_color=(0, 0, 0), **UNLIT)
    pixels_per_unit = H / (2 * D * math.tan(math.radians(fov) / 2))
    assert coverage(img).sum() == pytest.approx(area * pixels_per_unit**2, rel=0.02)


def test_flat_and_smooth_shading_differ_on_a_sphere_but_cover_the_same_disc():
    v, f = sphere()
    smooth = render_image(v, f, shading="smooth", size=(128, 128))
    flat = render_image(v, f, shading="flat", size=(128, 128))
    cov_s = (smooth != 255).any(axis=2).mean()
    cov_f = (flat != 255).any(axis=2).mean()
    assert cov_s > 0.3 and cov_f > 0.3 and abs(cov_s - cov_f) < 0.02
    diff = np.abs(smooth.astype(int) - flat.astype(int)).mean()
    assert diff > 1.0
    # lit from the viewer's side: the centre is brighter than the rim
    assert smooth[64, 64].mean() > smooth[64, 10:20].mean()


def test_scalar_colors_map_low_left_high_right(grid_rig):
    lut = matplotlib.colormaps["magma"]
    x = grid_rig.neutral[:, 0]
    flat = grid_rig.neutral * [1, 1, 0]
    img = render_image(flat, grid_rig.faces, colors=x, cmap="magma", size=(200, 200), **UNLIT)
    rows = img[90:110]
    covered = ~(rows == 255).all(axis=2)
    cols = np.flatnonzero(covered.any(axis=0))
    left, right = rows[:, cols[1]].mean(0), rows[:, cols[-2]].mean(0)
    np.testing.assert_allclose(left, np.array(lut(0.0)[:3]) * 255, atol=12)
    np.testing.assert_allclose(right, np.array(lut(1.0)[:3]) * 255, atol=12)


def test_camera_front_view_is_upright_and_not_mirrored():
    cam = Camera.fit([[-1, -1, -1], [1, 1, 1]], "front")
    sx, sy, *_ = cam.project(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]]), 100, 100)
    assert sx[0] > 50 > sx[1]  # +x (the subject's left) on the image's right
    assert sy[2] < 50 < sy[3]  # +y up (rows count downward)


@pytest.mark.parametrize("view", ["front", "three-quarter", "side", (1.0, 1.0, 1.0)])
@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_fitted_camera_keeps_all_box_corners_in_view(view, projection):
    lo, hi = np.array([-2.0, -3.0, -1.0]), np.array([2.0, 4.0, 1.5])
    cam = Camera.fit([lo, hi], view, projection=projection, margin=0.05, aspect=1.5)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    sx, sy, _, _, ok = cam.project(corners, 150, 100)
    assert ok.all()
    assert (sx >= 0).all() and (sx <= 150).all() and (sy >= 0).all() and (sy <= 100).all()
    # and tight: some corner reaches within the margin of an edge
    edge = min(sx.min(), 150 - sx.max(), sy.min() * 1.5, (100 - sy.max()) * 1.5)
    assert edge < 0.06 * 150


# ------------------------------------------------------------------ compositions
def test_grid_of_four_has_the_expected_tile_layout():
    v, f = quad(0, 0, 0, 0.5)
    lut = matplotlib.colormaps["viridis"]
    colors = [np.full(4, float(k)) for k in range(4)]
    img = render_grid([v] * 4, f, ncols=2, colors=colors, cmap="viridis", colorbar=False, pad=0,
                      tile_size=(60, 40), **UNLIT)
    assert img.shape == (80, 120, 3)
    for k in range(4):
        r, c = divmod(k, 2)
        centre = img[r * 40 + 20, c * 60 + 30]
        np.testing.assert_allclose(centre, np.array(lut(k / 3)[:3]) * 255, atol=2)
        assert (img[r * 40 + 1, c * 60 + 1] == WHITE).all()  # tile corners stay background


def test_grid_titles_and_colorbar_enlarge_the_image():
    v, f = quad(0, 0, 0, 0.5)
    plain = render_grid([v] * 4, f, ncols=2, pad=0, tile_size=(60, 40))
    titled = render_grid([v] * 4, f, ncols=2, pad=0, tile_size=(60, 40), titles=list("abcd"))
    barred = render_grid([v] * 4, f, ncols=2, pad=0, tile_size=(60, 40), colors=v[:, 0], colorbar_label="x")
    assert plain.shape == (80, 120, 3)
    assert titled.shape[0] > 80 and titled.shape[1] == 120
    assert barred.shape[0] == 80 and barred.shape[1] > 120
    # the colour bar column shows the colour map from end to end
    bar = barred[:, 120:].reshape(-1, 3).astype(int)
    for t in (0.05, 0.5, 0.95):
        want = np.array(matplotlib.colormaps["magma"](t)[:3]) * 255
        assert np.abs(bar - want).sum(axis=1).min() < 20


def test_render_frame_colorbar_only_when_asked_or_scalar(grid_rig):
    p, f = grid_rig.neutral, grid_rig.faces
    base = render_image(p, f, size=(96, 64))
    assert np.array_equal(render_frame(p, f, size=(96, 64)), base)
    with_bar = render_frame(p, f, size=(96, 64), colors=p[:, 0], colorbar_label="x (cm)")
    assert with_bar.shape[0] == 64 + 8 and with_bar.shape[1] > 96 + 8
    assert render_frame(p, f, size=(96, 64), colors=p[:, 0], colorbar=False).shape == (64, 96, 3)


def test_comparison_adds_a_heat_map_row(grid_rig):
    p, f = grid_rig.neutral, grid_rig.faces
    top = render_comparison([p, p], f, ["a", "b"], tile_size=(64, 64), pad=0)
    both = render_comparison([p, p], f, ["a", "b"], errors=[None, np.abs(p[:, 0])], units="cm",
                             tile_size=(64, 64), pad=0)
    assert both.shape[0] > 2 * 64 and both.shape[1] > top.shape[1]  # second row and a colour bar
    y0 = both.shape[0] - 64 - (both.shape[0] - 2 * 64) // 2  # the blank cell under "a"
    assert (both[y0 + 5: y0 + 60, 5:60] == 255).all()
    with pytest.raises(ShapeError, match="one entry per frame"):
        render_comparison([p, p], f, errors=[np.zeros(len(p))])
    with pytest.raises(BlendrigError, match="all entries are None"):
        render_comparison([p, p], f, errors=[None, None])


def test_render_rig_still_and_sheet(grid_rig):
    still = render_rig(grid_rig, size=(80, 80))
    assert still.shape == (80, 80, 3) and (still != 255).any()
    w = np.linspace(0, 1, 20)[:, None] * np.ones(grid_rig.K)
    sheet = render_rig(grid_rig, w, frames_idx=[0, 19], size=(50, 50), pad=0)
    assert sheet.shape[1] == 100 and sheet.shape[0] > 50  # one row of two, titled "frame i"
    with pytest.raises(BlendrigError, match=r"frames_idx must lie in 0..19"):
        render_rig(grid_rig, w, frames_idx=[25])
    with pytest.raises(ShapeError, match="weights must have shape"):
        render_rig(grid_rig, np.zeros((3, grid_rig.K + 1)))


# ------------------------------------------------------------------ bad input
def test_invalid_inputs_raise_clear_errors(grid_rig):
    p, f = grid_rig.neutral, grid_rig.faces
    with pytest.raises(BlendrigError, match=r"faces index 999 out of range for 30 vertices"):
        render_image(p, np.array([[0, 1, 999]]))
    with pytest.raises(ShapeError, match=r"faces must have shape \(M, 3\)"):
        render_image(p, np.zeros((2, 4), dtype=int))
    with pytest.raises(ShapeError, match=r"positions must have shape \(\?, 3\)"):
        render_image(p[:, :2], f)
    with pytest.raises(BlendrigError, match="shading must be one of 'smooth', 'flat'; got 'gouraud'"):
        render_image(p, f, shading="gouraud")
    with pytest.raises(ShapeError, match=r"colors must have shape \(30,\) \(scalars\) or \(30, 3\)"):
        render_image(p, f, colors=np.zeros(7))
    with pytest.raises(BlendrigError, match="cmap 'nope'"):
        render_image(p, f, colors=p[:, 0], cmap="nope")
    with pytest.raises(BlendrigError, match="size must be"):
        render_image(p, f, size=(0, 10))
    with pytest.raises(ShapeError, match="NaN or inf"):
        render_image(np.where(np.arange(30)[:, None] == 3, np.nan, p), f)
    with pytest.raises(BlendrigError, match="view must be one of"):
        Camera.fit(p, "top")
    with pytest.raises(BlendrigError, match="eye and Camera.target must differ"):
        Camera(eye=(0, 0, 0), target=(0, 0, 0))
    with pytest.raises(BlendrigError, match="Camera.height must be a positive number"):
        Camera(eye=(0, 0, 1), target=(0, 0, 0), projection="orthographic")
    with pytest.raises(BlendrigError, match="camera must be a blendrig.render.Camera"):
        render_image(p, f, camera="front")
    with pytest.raises(BlendrigError, match="titles must have one entry per frame"):
        render_grid([p, p], f, titles=["one"])
    with pytest.raises(ShapeError, match=r"frames\[1\] must have shape \(30, 3\)"):
        render_grid([p, p[:5]], f)


# ------------------------------------------------------------------ PNG
def test_save_png_round_trips_and_is_atomic(tmp_path, grid_rig):
    img = render_image(grid_rig.neutral, grid_rig.faces, size=(40, 30))
    path = tmp_path / "a.png"
    save_png(img, path)
    assert np.array_equal(np.asarray(Image.open(path).convert("RGB")), img)
    before = path.read_bytes()
    with pytest.raises(ShapeError, match="uint8"):
        save_png(img.astype(np.float32), path)
    with pytest.raises(BlendrigError, match="does not exist"):
        save_png(img, tmp_path / "missing" / "b.png")
    assert path.read_bytes() == before
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.png"]  # no temporary left behind
    sheet = render_grid([grid_rig.neutral] * 2, grid_rig.faces, tile_size=(32, 32), path=tmp_path / "s.png")
    assert Image.open(tmp_path / "s.png").size == (sheet.shape[1], sheet.shape[0])


def test_inputs_are_not_modified(grid_rig):
    p = grid_rig.neutral.copy()
    c = p[:, 0].copy()
    render_image(p, grid_rig.faces, colors=c, size=(32, 32))
    assert np.array_equal(p, grid_rig.neutral) and np.array_equal(c, grid_rig.neutral[:, 0])


# ------------------------------------------------------------------ real data
def _region_mean(img, rows, cols):
    block = img[rows, cols].reshape(-1, 3)
    block = block[~(block == 255).all(axis=1)]
    return block.mean(axis=0)


def _check_front_view(p, f):
    """Front view of a face model: +x (the subject's left) on the right, +y at the top, framed."""
    lut = np.array([matplotlib.colormaps["coolwarm"](t)[:3] for t in (0.0, 1.0)]) * 255
    near = lambda c, k: np.abs(c - lut[k]).sum() < np.abs(c - lut[1 - k]).sum()  # noqa: E731
    by_x = render_image(p, f, colors=p[:, 0], cmap="coolwarm", size=(128, 128), **UNLIT)
    by_y = render_image(p, f, colors=p[:, 1], cmap="coolwarm", size=(128, 128), **UNLIT)
    assert near(_region_mean(by_x, slice(0, 128), slice(96, 128)), 1)  # +x on the right
    assert near(_region_mean(by_x, slice(0, 128), slice(0, 32)), 0)
    assert near(_region_mean(by_y, slice(0, 24), slice(0, 128)), 1)  # +y at the top
    assert near(_region_mean(by_y, slice(104, 128), slice(0, 128)), 0)
    shaded = render_image(p, f, size=(128, 128))
    assert 0.2 < (shaded != 255).any(axis=2).mean() < 0.9  # framed with a margin, not cropped
    assert (shaded[0] == 255).all() and (shaded[-1] == 255).all()
    assert (shaded[:, 0] == 255).all() and (shaded[:, -1] == 255).all()


@pytest.mark.slow
def test_ict_front_view_upright_and_subject_left_on_image_right(ict_rig):
    _check_front_view(ict_rig.neutral, ict_rig.faces)


@pytest.mark.slow
def test_facecap_front_view_upright_and_subject_left_on_image_right(facecap_glb):
    import warnings

    from blendrig import load

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its basisu textures are skipped with a warning
        rig = load(facecap_glb)
    _check_front_view(rig.neutral, rig.faces)


# --------------------------------------------------------------------------- textures, alpha, JPEG (issue 11)
def _textured_quad(z, texture, alpha_mode="OPAQUE", color=(1.0, 1.0, 1.0, 1.0)):
    from blendrig.io.gltf.scene import Material

    pos = np.array([[-1, -1, z], [1, -1, z], [1, 1, z], [-1, 1, z]], float)
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)  # glTF: v = 0 at the image's top
    return pos, uv, Material("m", np.asarray(color, float), texture, alpha_mode, 0.5, False)


def test_textured_quad_shows_its_texture_the_right_way_up():
    from blendrig.render.camera import Camera
    from blendrig.render.scene import render_assembled
    from blendrig.render.textured import pack_textures

    tex = np.zeros((2, 2, 4), np.uint8)
    tex[..., 3] = 255
    tex[0, 0, :3], tex[0, 1, :3], tex[1, 0, :3], tex[1, 1, :3] = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)
    pos, uv, mat = _textured_quad(0.0, 0)
    flat, table = pack_textures([np.repeat(np.repeat(tex, 8, 0), 8, 1)])
    a = {"positions": pos, "normals": np.tile([0, 0, 1.0], (4, 1)), "uvs": uv, "faces": np.array([[0, 1, 2], [0, 2, 3]]),
         "face_mat": np.zeros(2, np.int64), "colors": mat.color[None], "tex": np.array([0]), "cut": np.array([0.0]),
         "flat": flat, "table": table}
    cam = Camera((0, 0, 5), (0, 0, 0), projection="orthographic", height=1.0)
    img = render_assembled(a, cam, size=(64, 64), ambient=1.0, specular=0.0)
    assert tuple(img[16, 16]) == (255, 0, 0) and tuple(img[16, 48]) == (0, 255, 0)   # top row of the image
    assert tuple(img[48, 16]) == (0, 0, 255) and tuple(img[48, 48]) == (255, 255, 0)


def test_alpha_masked_texels_let_what_is_behind_show():
    from blendrig.render.camera import Camera
    from blendrig.render.scene import render_assembled
    from blendrig.render.textured import pack_textures

    hole = np.full((4, 4, 4), 255, np.uint8)
    hole[:, :2, 3] = 0  # the left half of the front quad is transparent
    front, uv, _ = _textured_quad(1.0, 0)
    back, _, _ = _textured_quad(0.0, -1)
    flat, table = pack_textures([hole])
    a = {"positions": np.concatenate([front, back]), "normals": np.tile([0, 0, 1.0], (8, 1)), "uvs": np.concatenate([uv, uv]),
         "faces": np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]), "face_mat": np.array([0, 0, 1, 1]),
         "colors": np.array([[1.0, 1, 1, 1], [0.0, 0, 1, 1]]), "tex": np.array([0, -1]), "cut": np.array([0.5, 0.0]),
         "flat": flat, "table": table}
    cam = Camera((0, 0, 5), (0, 0, 0), projection="orthographic", height=1.2)
    img = render_assembled(a, cam, size=(60, 60), ambient=1.0, specular=0.0)
    assert tuple(img[30, 15]) == (0, 0, 255) and tuple(img[30, 45]) == (255, 255, 255)


def test_save_image_by_suffix(tmp_path, grid_rig):
    from PIL import Image

    from blendrig.render.image import save_image

    img = render_image(grid_rig.neutral, grid_rig.faces, size=(32, 24))
    for name, fmt in (("a.png", "PNG"), ("a.jpg", "JPEG"), ("a.JPEG", "JPEG")):
        with Image.open(save_image(img, tmp_path / name)) as im:
            assert im.format == fmt and im.size == (32, 24)
    with pytest.raises(BlendrigError, match=r"images are written as \.png, \.jpg, \.jpeg; got suffix '\.bmp'"):
        save_image(img, tmp_path / "a.bmp")
    assert not (tmp_path / "a.bmp").exists()
