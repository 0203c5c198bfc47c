"""Numba kernels behind :mod:`espace_live.face.warp` (its conventions apply; see there).

Kept apart so the public module reads as its API; nothing outside ``warp.py`` calls these.
"""

from __future__ import annotations

import numpy as np

from espace_live.kernels import kernel

# --------------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------------

# Fixed-point bilinear weights for uint8 → uint8 warps: 10 bits per axis, so a weight is off by at
# most 1/2048 and a result by at most one grey level from float rounding (cv2 uses 5 bits).
_FRAC_BITS = 10
_ONE = 1 << _FRAC_BITS
_HALF = 1 << (2 * _FRAC_BITS - 1)


@kernel(inline="always")
def _edge(ax, ay, bx, by, orient):
    """Edge function ``(A, B, C, own)`` of the directed edge a → b, ≥ 0 on its inner side.

    Computed from the endpoints in a canonical (lexicographic) order and only then negated, so
    the two triangles sharing an edge get bit-for-bit opposite values; ``own`` (the gradient
    points into this side: A > 0, or A == 0 and B > 0) then gives a centre on the edge to
    exactly one of them.
    """
    s = orient
    if (ax > bx) or (ax == bx and ay > by):
        ax, ay, bx, by = bx, by, ax, ay
        s = -s
    dx = bx - ax
    dy = by - ay
    a = -dy * s
    b = dx * s
    return a, b, (dy * ax - dx * ay) * s, (a > 0.0) or (a == 0.0 and b > 0.0)


@kernel(inline="always")
def _setup_triangle(pts, i0, i1, i2):
    """Edge functions of a triangle: ``(inv, (A, B, C, own) × 3)``, edge k opposite vertex k.

    ``E_k = A x + B y + C`` is ≥ 0 inside whatever the orientation, and ``E_k · inv`` is the
    barycentric weight of vertex k. ``inv`` is 0.0 for a degenerate triangle.
    """
    x0 = np.float64(pts[i0, 0])
    y0 = np.float64(pts[i0, 1])
    x1 = np.float64(pts[i1, 0])
    y1 = np.float64(pts[i1, 1])
    x2 = np.float64(pts[i2, 0])
    y2 = np.float64(pts[i2, 1])
    area2 = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    orient = 1.0 if area2 > 0.0 else -1.0
    inv = 1.0 / abs(area2) if abs(area2) >= 1e-9 else 0.0
    e0 = _edge(x1, y1, x2, y2, orient)
    e1 = _edge(x2, y2, x0, y0, orient)
    e2 = _edge(x0, y0, x1, y1, orient)
    return inv, e0, e1, e2


@kernel(inline="always")
def _triangle_box(pts, i0, i1, i2, bx0, by0, bx1, by1):
    """Integer pixel range (half-open) of the centres the triangle can contain, within a box."""
    xmin = min(pts[i0, 0], pts[i1, 0], pts[i2, 0])
    xmax = max(pts[i0, 0], pts[i1, 0], pts[i2, 0])
    ymin = min(pts[i0, 1], pts[i1, 1], pts[i2, 1])
    ymax = max(pts[i0, 1], pts[i1, 1], pts[i2, 1])
    # Clip in float first so that wild points cannot overflow the integer conversion.
    xa = int(np.ceil(max(np.float64(xmin), bx0 - 1.0)))
    xb = int(np.floor(min(np.float64(xmax), bx1 + 1.0))) + 1
    ya = int(np.ceil(max(np.float64(ymin), by0 - 1.0)))
    yb = int(np.floor(min(np.float64(ymax), by1 + 1.0))) + 1
    return max(xa, bx0), max(ya, by0), min(xb, bx1), min(yb, by1)


@kernel(inline="always")
def _passes(e, own):
    return e > 0.0 or (e == 0.0 and own)


@kernel(inline="always")
def _row_span(e0, e1, e2, fy, xa, xb):
    """The exact run ``[xl, xr)`` of pixel centres of row ``fy`` inside the triangle.

    The edges' x-intercepts bound the run to within a pixel; the exact edge test trims both
    ends, so the result is the same as testing every pixel (a triangle's row is convex).
    Scalars only: numba keeps them in registers, where small arrays cost ≈ 4× more.
    """
    a0, b0, c0, o0 = e0
    a1, b1, c1, o1 = e1
    a2, b2, c2, o2 = e2
    r0 = b0 * fy + c0
    r1 = b1 * fy + c1
    r2 = b2 * fy + c2
    lo = np.float64(xa)
    hi = np.float64(xb - 1)
    if a0 > 0.0:
        lo = max(lo, -r0 / a0)
    elif a0 < 0.0:
        hi = min(hi, -r0 / a0)
    if a1 > 0.0:
        lo = max(lo, -r1 / a1)
    elif a1 < 0.0:
        hi = min(hi, -r1 / a1)
    if a2 > 0.0:
        lo = max(lo, -r2 / a2)
    elif a2 < 0.0:
        hi = min(hi, -r2 / a2)
    if hi < lo - 1.0:
        return xa, xa
    xl = max(int(np.floor(lo)), xa)
    xr = min(int(np.floor(hi)) + 2, xb)
    while xl < xr:
        fx = np.float64(xl)
        if _passes(a0 * fx + r0, o0) and _passes(a1 * fx + r1, o1) and _passes(a2 * fx + r2, o2):
            break
        xl += 1
    while xr > xl:
        fx = np.float64(xr - 1)
        if _passes(a0 * fx + r0, o0) and _passes(a1 * fx + r1, o1) and _passes(a2 * fx + r2, o2):
            break
        xr -= 1
    return xl, xr


@kernel(inline="always")
def _affine_from(inv, e0, e1, e2, pts, i0, i1, i2, j):
    """Coordinate ``j`` of the affine map taking the triangle onto ``pts[i0, i1, i2]``.

    Returns ``(dx, dy, c)`` with ``p_j = dx·x + dy·y + c``: the barycentric weights
    ``E_k · inv`` applied to the target corners, collected per term.
    """
    p0 = np.float64(pts[i0, j]) * inv
    p1 = np.float64(pts[i1, j]) * inv
    p2 = np.float64(pts[i2, j]) * inv
    return (
        e0[0] * p0 + e1[0] * p1 + e2[0] * p2,
        e0[1] * p0 + e1[1] * p1 + e2[1] * p2,
        e0[2] * p0 + e1[2] * p1 + e2[2] * p2,
    )


@kernel(inline="always")
def _fixed_weights(sx, sy, u0, v0):
    """The four integer bilinear weights (summing to ``_ONE²``) of ``(sx, sy)`` in the texel
    square whose top-left is ``(u0, v0)``."""
    iax = int((sx - u0) * _ONE + 0.5)
    iay = int((sy - v0) * _ONE + 0.5)
    return (_ONE - iax) * (_ONE - iay), iax * (_ONE - iay), (_ONE - iax) * iay, iax * iay


@kernel(inline="always")
def _fixed_sum(src, u0, v0, u1, v1, ch, wts):
    """Channel ``ch`` of a uint8 image, bilinear with :func:`_fixed_weights`, times ``_ONE²``."""
    w00, w01, w10, w11 = wts
    return (
        w00 * np.int32(src[v0, u0, ch])
        + w01 * np.int32(src[v0, u1, ch])
        + w10 * np.int32(src[v1, u0, ch])
        + w11 * np.int32(src[v1, u1, ch])
    )


@kernel(inline="always")
def _px_fixed(src, out, y, x, u0, v0, sx, sy, nch):
    """One uint8 → uint8 bilinear pixel with integer weights (``nch`` a literal where it can be,
    so that the channel loop unrolls)."""
    wts = _fixed_weights(sx, sy, u0, v0)
    for ch in range(nch):
        acc = _fixed_sum(src, u0, v0, u0 + 1, v0 + 1, ch, wts)
        out[y, x, ch] = (acc + _HALF) >> (2 * _FRAC_BITS)


@kernel(inline="always")
def _px_float(src, out, y, x, u0, v0, sx, sy, nch, add, to_u8):
    """One bilinear pixel in float32, optionally added to ``out``, optionally rounded to uint8."""
    ax = np.float32(sx - u0)
    ay = np.float32(sy - v0)
    for ch in range(nch):
        top = np.float32(src[v0, u0, ch])
        top += ax * (np.float32(src[v0, u0 + 1, ch]) - top)
        bot = np.float32(src[v0 + 1, u0, ch])
        bot += ax * (np.float32(src[v0 + 1, u0 + 1, ch]) - bot)
        v = top + ay * (bot - top)
        if add:
            v += np.float32(out[y, x, ch])
        if to_u8:
            v = min(max(np.floor(v + np.float32(0.5)), np.float32(0.0)), np.float32(255.0))
        out[y, x, ch] = v


@kernel(inline="always")
def _px_sample(src, out, p, u0, v0, sx, sy, nch):
    """One bilinear sample in float32 into row ``p`` of a texture."""
    ax = np.float32(sx - u0)
    ay = np.float32(sy - v0)
    for ch in range(nch):
        top = np.float32(src[v0, u0, ch])
        top += ax * (np.float32(src[v0, u0 + 1, ch]) - top)
        bot = np.float32(src[v0 + 1, u0, ch])
        bot += ax * (np.float32(src[v0 + 1, u0 + 1, ch]) - bot)
        out[p, ch] = top + ay * (bot - top)


@kernel(inline="always")
def _sample_at(x, dx, dy, cx, cy, w, h, clamp):
    """Source position ``(dx·x + cx, dy·x + cy)`` of destination column ``x`` and its top-left
    texel; ``clamp`` keeps both inside the image."""
    fx = np.float64(x)
    sx = dx * fx + cx
    sy = dy * fx + cy
    if clamp:
        sx = min(max(sx, 0.0), w - 1.0)
        sy = min(max(sy, 0.0), h - 1.0)
        return sx, sy, min(int(sx), w - 2), min(int(sy), h - 2)
    return sx, sy, int(sx), int(sy)


@kernel(inline="always")
def _row_fixed(src, out, y, xl, xr, dx, dy, cx, cy, nch, clamp):
    """Pixels ``xl..xr-1`` of row ``y`` from ``src`` at ``(dx·x + cx, dy·x + cy)``, uint8.

    ``clamp`` False promises that every sample lies in ``[0, w-1) × [0, h-1)`` (≈ 15 % faster).
    """
    h = src.shape[0]
    w = src.shape[1]
    for x in range(xl, xr):
        sx, sy, u0, v0 = _sample_at(x, dx, dy, cx, cy, w, h, clamp)
        _px_fixed(src, out, y, x, u0, v0, sx, sy, nch)


@kernel(inline="always")
def _row_float(src, out, y, xl, xr, dx, dy, cx, cy, nch, add, to_u8, clamp):
    """As :func:`_row_fixed` with float32 weights, optional add and uint8 rounding."""
    h = src.shape[0]
    w = src.shape[1]
    for x in range(xl, xr):
        sx, sy, u0, v0 = _sample_at(x, dx, dy, cx, cy, w, h, clamp)
        _px_float(src, out, y, x, u0, v0, sx, sy, nch, add, to_u8)


@kernel(inline="always")
def _inside_source(pts, i0, i1, i2, w, h):
    """Whether a triangle's samples all fall in ``[0, w-1) × [0, h-1)`` (no clamping needed).

    Samples lie in the source triangle, a convex set; the margin covers rounding.
    """
    lo_x = min(pts[i0, 0], pts[i1, 0], pts[i2, 0])
    hi_x = max(pts[i0, 0], pts[i1, 0], pts[i2, 0])
    lo_y = min(pts[i0, 1], pts[i1, 1], pts[i2, 1])
    hi_y = max(pts[i0, 1], pts[i1, 1], pts[i2, 1])
    return lo_x >= 0.01 and lo_y >= 0.01 and hi_x <= w - 1.01 and hi_y <= h - 1.01


@kernel()
def _warp_kernel(
    src, src_pts, dst_pts, tris, out, alpha, write_alpha, bx0, by0, bx1, by1, fixed, to_u8, add
):
    """Backward-map every pixel inside each destination triangle to ``src`` (bilinear).

    ``fixed``: integer weights (uint8 → uint8 replace only); ``to_u8``: round and clip the
    result; ``add``: add the sample to ``out`` instead of replacing it.
    """
    nch = out.shape[2]
    for t in range(tris.shape[0]):
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        inv, e0, e1, e2 = _setup_triangle(dst_pts, i0, i1, i2)
        if inv == 0.0:
            continue
        xa, ya, xb, yb = _triangle_box(dst_pts, i0, i1, i2, bx0, by0, bx1, by1)
        ux, uy, uc = _affine_from(inv, e0, e1, e2, src_pts, i0, i1, i2, 0)
        vx, vy, vc = _affine_from(inv, e0, e1, e2, src_pts, i0, i1, i2, 1)
        clamp = not _inside_source(src_pts, i0, i1, i2, src.shape[1], src.shape[0])
        for y in range(ya, yb):
            fy = np.float64(y)
            xl, xr = _row_span(e0, e1, e2, fy, xa, xb)
            cx = uy * fy + uc
            cy = vy * fy + vc
            # A literal channel count lets the channel loop unroll (≈ 25 % faster); the
            # branches sit outside the pixel loop.
            if fixed:
                if nch == 3:
                    _row_fixed(src, out, y, xl, xr, ux, vx, cx, cy, 3, clamp)
                else:
                    _row_fixed(src, out, y, xl, xr, ux, vx, cx, cy, nch, clamp)
            elif nch == 3:
                _row_float(src, out, y, xl, xr, ux, vx, cx, cy, 3, add, to_u8, clamp)
            elif nch == 1:
                _row_float(src, out, y, xl, xr, ux, vx, cx, cy, 1, add, to_u8, clamp)
            else:
                _row_float(src, out, y, xl, xr, ux, vx, cx, cy, nch, add, to_u8, clamp)
            if write_alpha:
                alpha[y, xl:xr] = 1.0


@kernel()
def _densify(tex, fill, dense):
    """Lay the texture out in the reference frame, each outside pixel copying its nearest texel."""
    for r in range(fill.shape[0]):
        for c in range(fill.shape[1]):
            k = fill[r, c]
            for ch in range(tex.shape[1]):
                dense[r, c, ch] = tex[k, ch]


@kernel()
def triangle_affines(pts, tris, ref_tri_inv, aff):
    """Per triangle, the affine map reference pixel → image: ``aff[t] = (2, 3)``.

    ``ref_tri_inv[t, k]`` gives the barycentric weight of corner k as an affine function of the
    reference pixel (from the texture sampler), so the map is Σ_k pts[corner k] · tri_inv[t, k].
    """
    for t in range(tris.shape[0]):
        for j in range(2):
            p0 = np.float64(pts[tris[t, 0], j])
            p1 = np.float64(pts[tris[t, 1], j])
            p2 = np.float64(pts[tris[t, 2], j])
            for c in range(3):
                aff[t, j, c] = (
                    ref_tri_inv[t, 0, c] * p0
                    + ref_tri_inv[t, 1, c] * p1
                    + ref_tri_inv[t, 2, c] * p2
                )


@kernel()
def _sample_kernel(image, pts, tris, tri_inv, tri_index, rows, cols, out):
    aff = np.empty((tris.shape[0], 2, 3))
    triangle_affines(pts, tris, tri_inv, aff)
    h = image.shape[0]
    w = image.shape[1]
    clamp = np.empty(tris.shape[0], dtype=np.bool_)
    for t in range(tris.shape[0]):
        clamp[t] = not _inside_source(pts, tris[t, 0], tris[t, 1], tris[t, 2], w, h)
    nch = image.shape[2]
    wm = w - 1.0
    hm = h - 1.0
    for p in range(tri_index.shape[0]):
        t = tri_index[p]
        u = np.float64(cols[p])
        v = np.float64(rows[p])
        sx = aff[t, 0, 0] * u + aff[t, 0, 1] * v + aff[t, 0, 2]
        sy = aff[t, 1, 0] * u + aff[t, 1, 1] * v + aff[t, 1, 2]
        if clamp[t]:
            sx = min(max(sx, 0.0), wm)
            sy = min(max(sy, 0.0), hm)
            u0 = min(int(sx), w - 2)
            v0 = min(int(sy), h - 2)
        else:
            u0 = int(sx)
            v0 = int(sy)
        if nch == 3:
            _px_sample(image, out, p, u0, v0, sx, sy, 3)
        else:
            _px_sample(image, out, p, u0, v0, sx, sy, nch)


@kernel()
def _raster_reference(pts, tris, tri_map, bary_map, tri_inv):
    """Label each reference pixel with its triangle and barycentrics; keep each triangle's
    edge functions scaled by 1/area2 (barycentric weights as affine functions of x, y)."""
    h = tri_map.shape[0]
    w = tri_map.shape[1]
    for t in range(tris.shape[0]):
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        inv, e0, e1, e2 = _setup_triangle(pts, i0, i1, i2)
        if inv == 0.0:
            continue
        tri_inv[t, 0, 0], tri_inv[t, 0, 1], tri_inv[t, 0, 2] = e0[0] * inv, e0[1] * inv, e0[2] * inv
        tri_inv[t, 1, 0], tri_inv[t, 1, 1], tri_inv[t, 1, 2] = e1[0] * inv, e1[1] * inv, e1[2] * inv
        tri_inv[t, 2, 0], tri_inv[t, 2, 1], tri_inv[t, 2, 2] = e2[0] * inv, e2[1] * inv, e2[2] * inv
        xa, ya, xb, yb = _triangle_box(pts, i0, i1, i2, 0, 0, w, h)
        for y in range(ya, yb):
            fy = np.float64(y)
            xl, xr = _row_span(e0, e1, e2, fy, xa, xb)
            for x in range(xl, xr):
                fx = np.float64(x)
                tri_map[y, x] = t
                for k in range(3):
                    bary_map[y, x, k] = (
                        tri_inv[t, k, 0] * fx + tri_inv[t, k, 1] * fy + tri_inv[t, k, 2]
                    )


@kernel()
def _composite_kernel(dst, src, alpha, x0, y0, x1, y1, clip_src):
    if dst.shape[2] == 3:
        _composite_rows(dst, src, alpha, x0, y0, x1, y1, clip_src, 3)
    else:
        _composite_rows(dst, src, alpha, x0, y0, x1, y1, clip_src, dst.shape[2])


@kernel(inline="always")
def _composite_rows(dst, src, alpha, x0, y0, x1, y1, clip_src, nch):
    for y in range(y0, y1):
        for x in range(x0, x1):
            a = np.float32(alpha[y, x])
            if not a > 0.0:
                continue  # untouched (also for NaN): bit-identical to dst
            if a > 1.0:
                a = np.float32(1.0)
            for ch in range(nch):
                d = np.float32(dst[y, x, ch])
                s = np.float32(src[y, x, ch])
                if clip_src:
                    s = min(max(s, np.float32(0.0)), np.float32(255.0))
                v = np.floor(d + a * (s - d) + np.float32(0.5))
                dst[y, x, ch] = min(max(v, np.float32(0.0)), np.float32(255.0))


@kernel()
def _convex_spans(poly, y0, spans):
    """Per row ``y0 + i``, the run ``[lo, hi)`` of pixel centres inside a convex polygon.

    Empty rows get ``lo == hi == 0``. The polygon is ``(K, 2)`` x, y in either orientation.
    """
    n = poly.shape[0]
    for i in range(spans.shape[0]):
        fy = np.float64(y0 + i)
        lo = np.inf
        hi = -np.inf
        for k in range(n):
            ax = np.float64(poly[k, 0])
            ay = np.float64(poly[k, 1])
            bx = np.float64(poly[(k + 1) % n, 0])
            by = np.float64(poly[(k + 1) % n, 1])
            if min(ay, by) <= fy <= max(ay, by):
                if ay == by:
                    lo = min(lo, ax, bx)
                    hi = max(hi, ax, bx)
                else:
                    x = ax + (fy - ay) * (bx - ax) / (by - ay)
                    lo = min(lo, x)
                    hi = max(hi, x)
        if lo > hi:
            spans[i, 0] = 0
            spans[i, 1] = 0
        else:
            # Clipped in float first: a wild vertex must not overflow the integer conversion.
            spans[i, 0] = int(np.ceil(max(lo, -1e7)))
            spans[i, 1] = int(np.floor(min(hi, 1e7))) + 1


#: LLVM's fast-math flags that keep NaN and infinity semantics: the clamps below must still turn a
#: NaN coordinate into an in-bounds index (with "nnan" they could be optimised away).
_SAFE_FASTMATH = {"contract", "arcp", "reassoc", "nsz", "afn"}


@kernel(fastmath=_SAFE_FASTMATH)
def _warp_blend_kernel(
    image, src_pts, dst_pts, ref_pts, tris, ref_tex, out, spans, bx0, by0, bx1, by1,
    opacity, cavity, cavity_k, cavity_rgb, cavity_image, use_image,
):
    """The synthesis in one pass over the destination mesh (see ``warp.warp_blend``).

    Measured at 1280×720 (77k face pixels): fast-math without "nnan", unsigned indices (no
    negative-index wraparound) and integer weights for the uint8 image take it from 2.35 to
    1.76 ms.
    """
    h = image.shape[0]
    w = image.shape[1]
    rh = ref_tex.shape[0]
    rw = ref_tex.shape[1]
    op = np.float32(opacity)
    k = np.float32(cavity_k)
    scale = np.float32(1.0 / (1 << (2 * _FRAC_BITS)))
    for t in range(tris.shape[0]):
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        inv, e0, e1, e2 = _setup_triangle(dst_pts, i0, i1, i2)
        if inv == 0.0:
            continue
        xa, ya, xb, yb = _triangle_box(dst_pts, i0, i1, i2, bx0, by0, bx1, by1)
        ux, uy, uc = _affine_from(inv, e0, e1, e2, src_pts, i0, i1, i2, 0)
        vx, vy, vc = _affine_from(inv, e0, e1, e2, src_pts, i0, i1, i2, 1)
        rx, ry, rc = _affine_from(inv, e0, e1, e2, ref_pts, i0, i1, i2, 0)
        qx, qy, qc = _affine_from(inv, e0, e1, e2, ref_pts, i0, i1, i2, 1)
        clamp = not _inside_source(src_pts, i0, i1, i2, w, h)
        for y in range(ya, yb):
            fy = np.float64(y)
            xl, xr = _row_span(e0, e1, e2, fy, xa, xb)
            xl = max(xl, spans[y - by0, 0])
            xr = min(xr, spans[y - by0, 1])
            cx = uy * fy + uc
            cy = vy * fy + vc
            rcx = ry * fy + rc
            rcy = qy * fy + qc
            for x in range(xl, xr):
                fx = np.float64(x)
                # The alpha first: most of the ring is feathered to 0 and needs no sample.
                ru = min(max(rx * fx + rcx, 0.0), rw - 1.0)
                rv = min(max(qx * fx + rcy, 0.0), rh - 1.0)
                iu = np.uint32(min(int(ru), rw - 2))
                iv = np.uint32(min(int(rv), rh - 2))
                iu1 = iu + np.uint32(1)
                iv1 = iv + np.uint32(1)
                au = np.float32(ru - iu)
                av = np.float32(rv - iv)
                t0 = ref_tex[iv, iu, 3]
                top = t0 + au * (ref_tex[iv, iu1, 3] - t0)
                b0 = ref_tex[iv1, iu, 3]
                bot = b0 + au * (ref_tex[iv1, iu1, 3] - b0)
                a = (top + av * (bot - top)) * op
                if not a > 0.0:
                    continue
                if a > 1.0:
                    a = np.float32(1.0)
                sx = ux * fx + cx
                sy = vx * fx + cy
                if clamp:
                    sx = min(max(sx, 0.0), w - 1.0)
                    sy = min(max(sy, 0.0), h - 1.0)
                u0 = np.uint32(min(int(sx), w - 2))
                v0 = np.uint32(min(int(sy), h - 2))
                u1 = u0 + np.uint32(1)
                v1 = v0 + np.uint32(1)
                wts = _fixed_weights(sx, sy, u0, v0)
                dark = k > 0.0 and cavity[y, x] > 0
                for ch in range(3):
                    s = np.float32(_fixed_sum(image, u0, v0, u1, v1, ch, wts)) * scale
                    if dark:
                        c = (np.float32(cavity_image[y, x, ch]) if use_image
                             else np.float32(cavity_rgb[ch]))
                        s += k * (c - s)
                    g0 = ref_tex[iv, iu, ch]
                    gt = g0 + au * (ref_tex[iv, iu1, ch] - g0)
                    g1 = ref_tex[iv1, iu, ch]
                    gb = g1 + au * (ref_tex[iv1, iu1, ch] - g1)
                    s = min(max(s + gt + av * (gb - gt), np.float32(0.0)), np.float32(255.0))
                    d = np.float32(image[y, x, ch])
                    out[y, x, ch] = np.uint8(d + a * (s - d) + np.float32(0.5))


@kernel()
def _scatter_texture(tex, index, dense, nch):
    """``dense[r, c, :nch] = tex[index[r, c]]``, or 0 where ``index`` is −1."""
    for r in range(index.shape[0]):
        for c in range(index.shape[1]):
            j = index[r, c]
            for ch in range(nch):
                dense[r, c, ch] = tex[j, ch] if j >= 0 else np.float32(0.0)
