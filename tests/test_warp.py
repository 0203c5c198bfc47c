"""Piecewise-affine warps, texture sampling, soft masks and compositing (espace_live.face.warp).

Synthetic images and small meshes of our own (grids and jittered rings triangulated by scipy),
so these tests do not depend on the real 468-point mesh.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import ConvexHull, Delaunay

from espace_live.errors import InputError
from espace_live.face import warp as W
from espace_live.face.geometry import apply_similarity, similarity_matrix

H, WIDTH = 240, 320


def _smooth_image() -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:WIDTH].astype(np.float64)
    r = 40 + 0.5 * xx + 20 * np.sin(xx / 23.0) * np.cos(yy / 31.0)
    g = 30 + 0.6 * yy + 15 * np.cos((xx + yy) / 29.0)
    b = 128 + 60 * np.sin(xx / 41.0 + yy / 37.0)
    return np.clip(np.stack([r, g, b], axis=2), 0, 255).round().astype(np.uint8)


@pytest.fixture(scope="module")
def smooth() -> np.ndarray:
    return _smooth_image()


@pytest.fixture(scope="module")
def noise() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (H, WIDTH, 3), dtype=np.uint8)


def _tris(points: np.ndarray) -> np.ndarray:
    return Delaunay(points).simplices.astype(np.int32)


@pytest.fixture(scope="module")
def grid() -> tuple[np.ndarray, np.ndarray]:
    """Integer-vertex grid: many pixel centres fall exactly on edges and vertices."""
    gx, gy = np.meshgrid(np.arange(60, 261, 20), np.arange(40, 201, 20))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)
    return pts, _tris(pts)


def _rings(seed: int = 0) -> np.ndarray:
    """A face-like disc of jittered rings in [-1, 1]², about 70 points."""
    rng = np.random.default_rng(seed)
    pts = [[0.0, 0.0]]
    for r, n in [(0.25, 8), (0.5, 14), (0.75, 20), (1.0, 26)]:
        th = 2 * np.pi * (np.arange(n) + rng.uniform(-0.2, 0.2, n)) / n
        rr = r * (1 + rng.uniform(-0.05, 0.05, n)) if r < 1 else np.full(n, r)
        pts += list(np.stack([rr * np.cos(th), rr * np.sin(th)], axis=1))
    return np.array(pts)


@pytest.fixture(scope="module")
def face() -> tuple[np.ndarray, np.ndarray]:
    """A jittered face-like mesh in the image (centre 160, 120; radius 90)."""
    unit = _rings()
    pts = (unit * 90 + [160, 120]).astype(np.float32)
    return pts, _tris(pts)


@pytest.fixture(scope="module")
def sampler() -> W.TextureSampler:
    unit = _rings()
    # A 128×128 reference frame; points on a 1/64 grid stay exact when shifted in float32.
    ref = (np.round((unit * 60 + 64) * 64) / 64).astype(np.float32)
    return W.build_sampler(ref, _tris(ref), size=(128, 128))


def _coverage(points: np.ndarray, tris: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    alpha = np.zeros(shape, np.float32)
    W.warp_piecewise_affine(
        np.zeros((*shape, 1), np.uint8),
        points,
        points,
        tris,
        out=np.zeros((*shape, 1), np.uint8),
        alpha_out=alpha,
    )
    return alpha > 0


# --------------------------------------------------------------------------------------------
# Rasterisation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["grid", "face"])
def test_mesh_covers_each_pixel_once_without_cracks(which: str, request) -> None:
    pts, tris = request.getfixturevalue(which)
    shape = (H, WIDTH)
    count = np.zeros(shape, np.int32)
    for t in range(len(tris)):
        count += _coverage(pts, tris[t : t + 1], shape)
    assert count.max() == 1
    union = _coverage(pts, tris, shape)
    np.testing.assert_array_equal(union, count == 1)
    # Every centre strictly inside the convex hull is covered; none outside the closed hull.
    eq = ConvexHull(pts.astype(np.float64)).equations
    yy, xx = np.mgrid[0:H, 0:WIDTH]
    centres = np.stack([xx.ravel(), yy.ravel(), np.ones(xx.size)], axis=1)
    signed = (centres @ eq.T).max(axis=1).reshape(shape)
    assert union[signed < -1e-9].all()
    assert not union[signed > 1e-9].any()


def test_identity_warp_is_exact_for_integer_points(grid, noise) -> None:
    pts, tris = grid
    out = np.full_like(noise, 7)
    alpha = np.zeros((H, WIDTH), np.float32)
    W.warp_piecewise_affine(noise, pts, pts, tris, out=out, alpha_out=alpha)
    m = alpha > 0
    assert m.sum() == 200 * 160  # the half-open grid box [60, 260) × [40, 200)
    np.testing.assert_array_equal(out[m], noise[m])
    assert (out[~m] == 7).all()  # nothing written outside the mesh


def test_identity_warp_with_fractional_points(face, noise) -> None:
    pts, tris = face
    out = np.zeros_like(noise)
    alpha = np.zeros((H, WIDTH), np.float32)
    W.warp_piecewise_affine(noise, pts, pts, tris, out=out, alpha_out=alpha)
    m = alpha > 0
    assert np.abs(out[m].astype(int) - noise[m]).max() <= 1
    assert (out[~m] == 0).all()


@pytest.mark.parametrize("out_dtype", [np.uint8, np.float32])
def test_global_affine_matches_cv2_warp_affine(face, smooth, out_dtype) -> None:
    pts, tris = face
    # dst = M·src; cv2.warpAffine(src, M) renders the same picture.
    m = similarity_matrix(1.15, 0.2, (0.0, 0.0))
    centre = np.array([160.0, 120.0])
    m[:, 2] = centre - m[:, :2] @ centre + [3.3, -2.6]
    dst_pts = apply_similarity(m, pts)
    out = np.zeros(smooth.shape, out_dtype)
    alpha = np.zeros((H, WIDTH), np.float32)
    W.warp_piecewise_affine(smooth, pts, dst_pts, tris, out=out, alpha_out=alpha)
    ref = cv2.warpAffine(
        smooth.astype(np.float32),
        m,
        (WIDTH, H),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    m_in = ndimage.binary_erosion(alpha > 0, iterations=2)
    assert m_in.sum() > 20000
    diff = np.abs(out[m_in].astype(np.float64) - ref[m_in])
    assert diff.max() <= 1.0


def test_samples_outside_the_source_replicate_its_border(face, smooth) -> None:
    pts, tris = face
    # Destination = source shifted right by 120 px: the left part reads beyond x < 0.
    m = similarity_matrix(1.0, 0.0, (120.0, 0.0))
    src_pts = apply_similarity(similarity_matrix(1.0, 0.0, (-120.0, 0.0)), pts)
    out = np.zeros(smooth.shape, np.float32)
    alpha = np.zeros((H, WIDTH), np.float32)
    W.warp_piecewise_affine(smooth, src_pts, pts, tris, out=out, alpha_out=alpha)
    ref = cv2.warpAffine(smooth.astype(np.float32), m, (WIDTH, H), borderMode=cv2.BORDER_REPLICATE)
    m_in = alpha > 0
    assert (src_pts[:, 0] < 0).any() and m_in.sum() > 20000
    np.testing.assert_allclose(out[m_in], ref[m_in], atol=1e-3)


def test_bbox_limits_the_writes(face, noise) -> None:
    pts, tris = face
    out = np.zeros_like(noise)
    alpha = np.zeros((H, WIDTH), np.float32)
    box = (100, 80, 180, 150)
    W.warp_piecewise_affine(noise, pts, pts + 1.5, tris, out=out, alpha_out=alpha, bbox=box)
    written = alpha > 0
    assert written[80:150, 100:180].all()
    written[80:150, 100:180] = False
    assert not written.any()
    outside = np.ones((H, WIDTH), bool)
    outside[80:150, 100:180] = False
    assert (out[outside] == 0).all()


def test_points_outside_the_image_clamp(face, smooth) -> None:
    pts, tris = face
    far = (pts - [160, 120]) * 3 + [40, 30]  # the mesh overhangs every border
    out = np.zeros_like(smooth)
    alpha = np.zeros((H, WIDTH), np.float32)
    W.warp_piecewise_affine(smooth, pts, far, tris, out=out, alpha_out=alpha)
    assert alpha.any()
    src_far = pts * 5 - 400  # source samples far outside: clamped to border pixels
    W.warp_piecewise_affine(smooth, src_far, pts, tris, out=out)


def test_degenerate_triangles_are_skipped(face, noise) -> None:
    pts, tris = face
    flat = pts.copy()
    flat[:, 1] = 50.0  # every triangle collapses to a line
    out = np.zeros_like(noise)
    alpha = np.zeros((H, WIDTH), np.float32)
    W.warp_piecewise_affine(noise, pts, flat, tris, out=out, alpha_out=alpha)
    assert not alpha.any()


# --------------------------------------------------------------------------------------------
# Texture sampling and rendering
# --------------------------------------------------------------------------------------------


def test_sampler_layout(sampler) -> None:
    w, h = sampler.size
    assert sampler.mask.shape == (h, w)
    assert sampler.n_pixels == int(sampler.mask.sum()) > 8000
    np.testing.assert_allclose(sampler.bary.sum(axis=1), 1.0, atol=1e-5)
    assert (sampler.bary >= -1e-6).all()
    # Row-major order; barycentrics reproduce the pixel position from the reference points.
    order = sampler.rows.astype(np.int64) * w + sampler.cols
    assert (np.diff(order) > 0).all()
    corners = sampler.ref_points[sampler.triangles[sampler.tri_index]]
    pos = np.einsum("pk,pkj->pj", sampler.bary, corners)
    np.testing.assert_allclose(pos, np.stack([sampler.cols, sampler.rows], 1), atol=1e-3)
    assert (sampler.fill[sampler.rows, sampler.cols] == np.arange(sampler.n_pixels)).all()


def test_fit_reference_frame() -> None:
    shape = _rings() * [80.0, 100.0] + [300.0, 200.0]
    ref, (w, h) = W.fit_reference_frame(shape, size_px=200, margin_px=2)
    assert max(w, h) in (200, 201) and ref.dtype == np.float32
    assert ref.min() >= 2.0 - 1e-4 and ref[:, 0].max() <= w - 2 and ref[:, 1].max() <= h - 2
    # Only a uniform scale and a shift.
    d0 = np.linalg.norm(shape[1:] - shape[0], axis=1)
    d1 = np.linalg.norm(ref[1:] - ref[0], axis=1)
    np.testing.assert_allclose(d1 / d0, d1[0] / d0[0], rtol=1e-5)
    sampler = W.build_sampler(ref, _tris(ref), size=(w, h))
    assert sampler.n_pixels > 0.5 * w * h


def test_sampler_from_mask(sampler) -> None:
    w, h = sampler.size
    mask = np.zeros((h, w), bool)
    mask[:, : w // 2] = True
    half = W.build_sampler(sampler.ref_points, sampler.triangles, mask=mask)
    assert half.n_pixels == int((sampler.mask & mask).sum())
    with pytest.raises(InputError):
        W.build_sampler(sampler.ref_points, sampler.triangles)


def test_sample_texture_integer_translation_is_exact(sampler, noise) -> None:
    pts = sampler.ref_points + np.float32([90, 50])
    tex = W.sample_texture(sampler, noise, pts)
    assert tex.shape == (sampler.n_pixels, 3) and tex.dtype == np.float32
    np.testing.assert_allclose(tex, noise[sampler.rows + 50, sampler.cols + 90], atol=1e-3)
    img = W.texture_to_image(sampler, tex)
    np.testing.assert_allclose(img[sampler.mask], tex)
    assert (img[~sampler.mask] == 0).all()


def test_sample_texture_follows_an_affine(sampler, smooth) -> None:
    m = similarity_matrix(1.3, -0.25, (75.0, 45.0))
    tex = np.empty((sampler.n_pixels, 3), np.float32)
    got = W.sample_texture(sampler, smooth, apply_similarity(m, sampler.ref_points), out=tex)
    assert got is tex
    # The reference frame pixel (x, y) reads the image at M·(x, y).
    ref = cv2.warpAffine(
        smooth.astype(np.float32),
        m,
        sampler.size,
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    np.testing.assert_allclose(tex, ref[sampler.rows, sampler.cols], atol=0.6)


def test_sample_then_render_round_trips(sampler, smooth) -> None:
    m = similarity_matrix(1.4, 0.1, (70.0, 30.0))
    pts = apply_similarity(m, sampler.ref_points)
    tex = W.sample_texture(sampler, smooth, pts)
    out = np.zeros_like(smooth)
    alpha = np.zeros((H, WIDTH), np.float32)
    W.render_texture(sampler, tex, pts, out=out, alpha_out=alpha)
    m_in = ndimage.binary_erosion(alpha > 0, iterations=2)
    assert m_in.sum() > 10000
    # Two bilinear resamplings of a smooth image: within a few grey levels.
    assert np.abs(out[m_in].astype(int) - smooth[m_in]).max() <= 3
    # At the reference shape itself the texture comes back exactly.
    tex0 = W.sample_texture(sampler, smooth, sampler.ref_points)
    back = np.zeros((128, 128, 3), np.float32)
    W.render_texture(sampler, tex0, sampler.ref_points, out=back)
    np.testing.assert_allclose(back[sampler.mask], tex0, atol=1e-3)


def test_render_texture_add_mode_and_one_channel(sampler, smooth) -> None:
    pts = sampler.ref_points + np.float32([100, 60])
    out = smooth.copy()
    alpha = np.zeros((H, WIDTH), np.float32)
    W.render_texture(
        sampler, np.zeros((sampler.n_pixels, 3)), pts, out=out, mode="add", alpha_out=alpha
    )
    np.testing.assert_array_equal(out, smooth)
    W.render_texture(sampler, np.full((sampler.n_pixels, 3), 300.0), pts, out=out, mode="add")
    m = alpha > 0
    assert (out[m] == 255).all() and (out[~m] == smooth[~m]).all()
    one = np.zeros((H, WIDTH), np.float32)
    W.render_texture(sampler, np.full(sampler.n_pixels, 0.25, np.float32), pts, out=one)
    np.testing.assert_allclose(one[m], 0.25)
    assert (one[~m] == 0).all()
    with pytest.raises(InputError):
        W.render_texture(sampler, np.zeros(5), pts, out=one)
    with pytest.raises(InputError):
        W.render_texture(sampler, np.zeros(sampler.n_pixels), pts, out=one, mode="mul")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# Masks and compositing
# --------------------------------------------------------------------------------------------


def _monotone_along_rays(
    mask: np.ndarray, centre: tuple[float, float], radius: float, *, tol: float = 1e-6
) -> None:
    """Non-increasing from the centre outwards along 36 rays (nearest-pixel reads, so a ray
    wobbles sideways by up to half a pixel: ``tol`` allows for that on a steep warped ramp)."""
    for th in np.linspace(0, 2 * np.pi, 36, endpoint=False):
        r = np.arange(0, radius, 0.5)
        xs = np.round(centre[0] + r * np.cos(th)).astype(int)
        ys = np.round(centre[1] + r * np.sin(th)).astype(int)
        ok = (xs >= 0) & (xs < mask.shape[1]) & (ys >= 0) & (ys < mask.shape[0])
        v = mask[ys[ok], xs[ok]]
        assert (np.diff(v) <= tol).all()


def test_reference_soft_mask(sampler) -> None:
    feather = 8.0
    soft = W.reference_soft_mask(sampler, feather_px=feather)
    assert soft.dtype == np.float32 and soft.shape == sampler.mask.shape
    assert (soft[~sampler.mask] == 0).all()
    dist = ndimage.distance_transform_edt(np.pad(sampler.mask, 1))[1:-1, 1:-1]
    np.testing.assert_array_equal(soft[dist >= feather + 0.5], 1.0)
    inner = (dist > 0) & (dist < feather + 0.5)
    assert ((soft[inner] > 0) & (soft[inner] < 1)).all()
    _monotone_along_rays(soft, (64.0, 64.0), 70)
    # Exactly monotone in the distance to the border.
    order = np.argsort(dist[sampler.mask], kind="stable")
    assert (np.diff(soft[sampler.mask][order]) >= 0).all()
    hard = W.reference_soft_mask(sampler, feather_px=0)
    np.testing.assert_array_equal(hard, sampler.mask.astype(np.float32))


def test_warped_soft_mask(sampler) -> None:
    soft = W.reference_soft_mask(sampler, feather_px=6)
    tex = W.soft_mask_texture(sampler, soft)
    m = similarity_matrix(1.5, 0.3, (60.0, 20.0))
    pts = apply_similarity(m, sampler.ref_points)
    out = np.full((H, WIDTH), 5.0, np.float32)
    box = W.warp_soft_mask(sampler, soft, pts, out=out)
    # The same as rendering the mask's texture, but for the border pixels, which fade to zero
    # rather than repeat the outermost texel (at most the first step of the ramp).
    rendered = np.zeros((H, WIDTH), np.float32)
    W.render_texture(sampler, tex, pts, out=rendered)
    np.testing.assert_allclose(
        out[box[1] : box[3], box[0] : box[2]], rendered[box[1] : box[3], box[0] : box[2]], atol=0.03
    )
    x0, y0, x1, y1 = box
    inside_box = np.zeros((H, WIDTH), bool)
    inside_box[y0:y1, x0:x1] = True
    assert (out[~inside_box] == 5.0).all()  # untouched outside the box
    roi = out[y0:y1, x0:x1]
    assert roi.min() == 0.0 and roi.max() == 1.0
    centre = apply_similarity(m, np.array([[64.0, 64.0]]))[0]
    assert out[round(centre[1]), round(centre[0])] == 1.0
    _monotone_along_rays(np.where(inside_box, out, 0), tuple(centre), 100, tol=0.05)
    # It is the reference mask carried by the warp: sampling it back at the shape returns it.
    back = W.sample_texture(sampler, out[:, :, None], pts)[:, 0]
    inner = W.reference_soft_mask(sampler, feather_px=1)[sampler.rows, sampler.cols] == 1
    assert np.abs(back - tex)[inner].max() < 0.1


def test_feather_mask_in_the_image(face) -> None:
    pts, tris = face
    mask = W.feather_mask(pts, shape=(H, WIDTH), feather_px=10)
    assert mask.dtype == np.float32 and mask.shape == (H, WIDTH)
    hull = Delaunay(pts)
    yy, xx = np.mgrid[0:H, 0:WIDTH]
    centres = np.stack([xx.ravel(), yy.ravel()], 1).astype(np.float64)
    inside = (hull.find_simplex(centres) >= 0).reshape(H, WIDTH)
    grown = ndimage.binary_dilation(inside, iterations=2)
    assert (mask[~grown] == 0).all()
    deep = ndimage.distance_transform_edt(inside) > 12
    assert (mask[deep] == 1).all()
    _monotone_along_rays(mask, (160.0, 120.0), 110)
    # A triangle subset gives a smaller region; `out` is written only near the points.
    sub = W.feather_mask(pts, tris[:5], shape=(H, WIDTH), feather_px=0)
    assert 0 < sub.sum() < (mask > 0).sum()
    buf = np.full((H, WIDTH), 3.0, np.float32)
    W.feather_mask(pts[:8], shape=(H, WIDTH), feather_px=4, out=buf)
    x0, y0, x1, y1 = W.mesh_bbox(pts[:8], shape=(H, WIDTH), margin=2)
    rest = np.ones((H, WIDTH), bool)
    rest[y0:y1, x0:x1] = False
    assert (buf[rest] == 3.0).all()


@pytest.mark.parametrize("src_dtype", [np.uint8, np.float32])
def test_composite(smooth, noise, src_dtype) -> None:
    rng = np.random.default_rng(5)
    src = noise.astype(src_dtype)
    if src_dtype == np.float32:
        src = src + rng.uniform(-0.49, 0.49, src.shape).astype(np.float32)
    alpha = rng.uniform(0, 1, (H, WIDTH)).astype(np.float32)
    alpha[:, :50] = 0.0
    alpha[:, 50:100] = 1.0
    dst = smooth.copy()
    W.composite(dst, src, alpha)
    np.testing.assert_array_equal(dst[:, :50], smooth[:, :50])  # alpha 0: bit-identical
    np.testing.assert_array_equal(dst[:, 50:100], np.round(src[:, 50:100]).astype(np.uint8))
    d = smooth.astype(np.float64)
    want = np.floor(d + alpha[..., None].astype(np.float64) * (src.astype(np.float64) - d) + 0.5)
    assert np.abs(dst.astype(np.float64) - want).max() <= 1  # float32 arithmetic at half-ties
    assert np.mean(dst == want) > 0.999


def test_composite_touches_only_the_bbox(smooth, noise) -> None:
    dst = smooth.copy()
    alpha = np.ones((H, WIDTH), np.float32)
    W.composite(dst, noise, alpha, bbox=(30, 20, 90, 70))
    np.testing.assert_array_equal(dst[20:70, 30:90], noise[20:70, 30:90])
    rest = np.ones((H, WIDTH), bool)
    rest[20:70, 30:90] = False
    np.testing.assert_array_equal(dst[rest], smooth[rest])
    with pytest.raises(InputError):
        W.composite(dst.astype(np.float32), noise, alpha)
    with pytest.raises(InputError):
        W.composite(dst, noise, alpha.astype(np.float64))


def test_live_chain_restyle_shape_and_texture(sampler, smooth) -> None:
    """Warp the face to a new shape, add a texture change, composite with the warped mask."""
    pts, new, delta, soft, _ref = _live_chain(sampler, angle=0.0)
    frame, alpha, _box = _four_passes(sampler, smooth, pts, new, delta, soft)
    full = alpha == 1.0
    assert full.sum() > 5000
    np.testing.assert_array_equal(frame[alpha == 0], smooth[alpha == 0])
    # Where the mask is full, the output is the warped face brightened by about 10.
    ref = np.zeros_like(smooth)
    W.warp_piecewise_affine(smooth, pts, new, sampler.triangles, out=ref)
    diff = frame[full].astype(int) - ref[full]
    assert abs(diff.mean() - 10) < 0.5


def _live_chain(sampler, *, angle: float = 0.1):
    """The face in the image (scale 1.4, ``angle``), a smooth shape change, a texture change
    of about 10, the soft mask, and Δg with the mask as warp_blend's reference image."""
    pts = apply_similarity(similarity_matrix(1.4, angle, (70.0, 30.0)), sampler.ref_points)
    new = pts.copy()
    new[:, 1] += 2.0 * np.sin(new[:, 0] / 20.0)  # a smooth shape change
    rng = np.random.default_rng(2)
    delta = (10.0 + rng.normal(0, 3, (sampler.n_pixels, 3))).astype(np.float32)
    soft = W.reference_soft_mask(sampler, feather_px=5)
    ref = np.zeros((*soft.shape, 4), np.float32)
    index = np.full(soft.shape, -1, np.int32)
    index[sampler.rows, sampler.cols] = np.arange(sampler.n_pixels, dtype=np.int32)
    W.scatter_texture(delta, index, out=ref)
    ref[:, :, 3] = soft
    return pts, new, delta, soft, ref


def _four_passes(sampler, image, pts, new, delta, soft):
    """The live chain as separate passes: warp, texture add, mask warp, composite."""
    frame = image.copy()
    warped = image.copy()
    W.warp_piecewise_affine(image, pts, new, sampler.triangles, out=warped)
    W.render_texture(sampler, delta, new, out=warped, mode="add")
    alpha = np.zeros((H, WIDTH), np.float32)
    box = W.warp_soft_mask(sampler, soft, new, out=alpha)
    W.composite(frame, warped, alpha, bbox=box)
    return frame, alpha, box


def test_warp_blend_is_the_live_chain_in_one_pass(sampler, smooth) -> None:
    """The fused pass against warp + texture add + mask warp + composite: the same frame up
    to the chain's two intermediate roundings to uint8."""
    pts, new, delta, soft, ref = _live_chain(sampler)
    chain, alpha, box = _four_passes(sampler, smooth, pts, new, delta, soft)

    fused = smooth.copy()
    W.warp_blend(smooth, pts, new, sampler, ref, out=fused, bbox=box)
    diff = np.abs(fused.astype(int) - chain)
    assert (chain != smooth).any(axis=2).sum() > 5000
    # Pixels near the border read Δg bilinearly across it (0 outside), the chain does not.
    inner = ndimage.binary_erosion(alpha > 0, iterations=3)
    assert diff[inner].max() <= 2 and diff[inner].mean() < 0.6
    np.testing.assert_array_equal(fused[alpha == 0], smooth[alpha == 0])


def test_warp_blend_opacity_spans_and_cavity(sampler, smooth) -> None:
    pts, new, _delta, _soft, ref = _live_chain(sampler)
    box = W.mesh_bbox(new, shape=smooth.shape, margin=2)
    out = smooth.copy()
    W.warp_blend(smooth, pts, new, sampler, ref, out=out, bbox=box, opacity=0.0)
    np.testing.assert_array_equal(out, smooth)
    # The spans: only the columns left of the mesh's middle may change.
    x0, y0, x1, y1 = box
    mid = (x0 + x1) // 2
    spans = np.tile(np.array([x0, mid], np.int32), (y1 - y0, 1))
    half = smooth.copy()
    W.warp_blend(smooth, pts, new, sampler, ref, out=half, bbox=box, spans=spans)
    changed = (half != smooth).any(axis=2)
    assert changed[:, :mid].sum() > 2000 and not changed[:, mid:].any()
    # The cavity pulls the marked pixels towards its colour.
    cavity = np.zeros(smooth.shape[:2], np.uint8)
    cavity[100:140, 140:180] = 1
    plain = smooth.copy()
    W.warp_blend(smooth, pts, new, sampler, ref, out=plain, bbox=box)
    dark = smooth.copy()
    W.warp_blend(smooth, pts, new, sampler, ref, out=dark, bbox=box, cavity=cavity,
                 cavity_strength=1.0, cavity_rgb=(0.0, 0.0, 0.0))
    inside = cavity > 0
    delta_at = ref[:, :, :3].max()
    assert dark[inside].max() <= delta_at + 1
    np.testing.assert_array_equal(dark[~inside], plain[~inside])
    with pytest.raises(InputError):
        W.warp_blend(smooth, pts, new, sampler, ref[:, :, :3], out=out, bbox=box)


def test_convex_row_spans_match_the_pixel_centre_test() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        pts = rng.uniform(10, 90, (12, 2))
        hull = pts[ConvexHull(pts).vertices].astype(np.float32)
        spans = W.convex_row_spans(hull, y0=0, y1=100)
        yy, xx = np.mgrid[0:100, 0:100]
        inside = Delaunay(hull).find_simplex(np.stack([xx.ravel(), yy.ravel()], 1)) >= 0
        inside = inside.reshape(100, 100)
        from_spans = (xx >= spans[:, :1]) & (xx < spans[:, 1:])
        # Centres exactly on an edge may go either way.
        assert (from_spans != inside).sum() <= 2


def test_scatter_texture() -> None:
    tex = np.arange(12, dtype=np.float32).reshape(4, 3)
    index = np.array([[0, -1], [3, 2]], np.int32)
    out = np.full((2, 2, 4), 7.0, np.float32)
    W.scatter_texture(tex, index, out=out)
    np.testing.assert_array_equal(out[:, :, :3], [[tex[0], [0, 0, 0]], [tex[3], tex[2]]])
    assert (out[:, :, 3] == 7.0).all()
    with pytest.raises(InputError):
        W.scatter_texture(tex, np.array([[4]], np.int32), out=np.zeros((1, 1, 3), np.float32))


def test_input_validation(face, noise) -> None:
    pts, tris = face
    with pytest.raises(InputError):
        W.warp_piecewise_affine(noise, pts, pts[:-1], tris)
    with pytest.raises(InputError):
        W.warp_piecewise_affine(noise, pts, pts, tris + 1000)
    with pytest.raises(InputError):
        W.warp_piecewise_affine(noise.astype(np.int16), pts, pts, tris)
    with pytest.raises(InputError):
        W.warp_piecewise_affine(noise, pts, pts, tris, out=noise)
    bad = pts.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError):
        W.warp_piecewise_affine(noise, pts, bad, tris)
    out = W.warp_piecewise_affine(noise, pts, pts, tris)
    assert out.shape == noise.shape and out.dtype == np.uint8
