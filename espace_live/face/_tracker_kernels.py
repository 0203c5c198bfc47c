"""Numba kernels of the eigen-tracker (see :mod:`espace_live.face.tracker`).

Every kernel writes into preallocated arrays; the plain functions in ``tracker.py`` own the
checks. Points are x, y; reference pixels are addressed by (col, row) = (x, y).
"""

from __future__ import annotations

import numpy as np

from espace_live.face._warp_kernels import triangle_affines as _warp_triangle_affines
from espace_live.kernels import kernel


@kernel()
def triangle_affines(pts, tris, tri_inv, aff, aff32):
    """Per triangle the affine map reference pixel → image: ``aff[t]`` (2, 3) float64
    (:func:`~espace_live.face._warp_kernels.triangle_affines`), and ``aff32[t]`` (6,) its
    float32 copy, row-major."""
    _warp_triangle_affines(pts, tris, tri_inv, aff)
    for t in range(tris.shape[0]):
        for j in range(2):
            for c in range(3):
                aff32[t, 3 * j + c] = aff[t, j, c]


@kernel(fastmath=True)
def grey_error(grey, x0, y0, x1, y1, ox, oy, sc, aff, tri_idx, cols, rows, a0, err):
    """Sample the grey image at the warped reference pixels: ``err = grey(W(x)) − a0``.

    ``grey`` is a uint8 grey frame, or a pyramid level of one: image point (x, y) is read at
    ``((x − ox)·sc, (y − oy)·sc)``. ``aff`` is the (M, 6) float32 copy of the triangle affines
    (float32 arithmetic is ≈ 25 % faster here and exact to ≈ 1e-4 px at 640×480). Bilinear,
    clamped to the box ``[x0, x1) × [y0, y1)`` of ``grey`` that holds valid values (at least
    2×2; at the image border the same clamp as the texture sampler's). Returns Σ err².
    """
    fx0 = np.float32(x0)
    fy0 = np.float32(y0)
    xm = np.float32(x1 - 1)
    ym = np.float32(y1 - 1)
    fox = np.float32(ox)
    foy = np.float32(oy)
    fsc = np.float32(sc)
    sse = 0.0
    for p in range(tri_idx.shape[0]):
        t = tri_idx[p]
        u = cols[p]
        v = rows[p]
        sx = min(max((aff[t, 0] * u + aff[t, 1] * v + aff[t, 2] - fox) * fsc, fx0), xm)
        sy = min(max((aff[t, 3] * u + aff[t, 4] * v + aff[t, 5] - foy) * fsc, fy0), ym)
        u0 = min(np.int32(sx), x1 - 2)
        v0 = min(np.int32(sy), y1 - 2)
        ax = sx - np.float32(u0)
        ay = sy - np.float32(v0)
        g00 = np.float32(grey[v0, u0])
        g01 = np.float32(grey[v0, u0 + 1])
        g10 = np.float32(grey[v0 + 1, u0])
        g11 = np.float32(grey[v0 + 1, u0 + 1])
        top = g00 + ax * (g01 - g00)
        bot = g10 + ax * (g11 - g10)
        e = top + ay * (bot - top) - a0[p]
        err[p] = e
        sse += e * e
    return sse


@kernel(fastmath=True)
def matvec(mt, x, nrows, out):
    """``out[:nrows] = mt[:nrows] @ x`` with rows of ``mt`` contiguous (vectorised dots)."""
    n = x.shape[0]
    for k in range(nrows):
        acc = np.float32(0.0)
        row = mt[k]
        for p in range(n):
            acc += row[p] * x[p]
        out[k] = acc


@kernel()
def iterate(
    grey,
    box,
    ox,
    oy,
    sc,
    pts,
    tris,
    tri_inv,
    aff,
    aff32,
    tri_idx,
    cols,
    rows,
    a0,
    mt,
    prior,
    bs,
    err,
    delta,
):
    """One Gauss–Newton step's pixel work: affines, sampled error, then the increment
    ``delta = R · err + prior · bs`` (the second term the shape prior's pull to the mean).

    Returns Σ err² (before the step).
    """
    triangle_affines(pts, tris, tri_inv, aff, aff32)
    x0, y0, x1, y1 = box
    sse = grey_error(grey, x0, y0, x1, y1, ox, oy, sc, aff32, tri_idx, cols, rows, a0, err)
    matvec(mt, err, mt.shape[0], delta)
    for k in range(prior.shape[0]):
        acc = 0.0
        for j in range(prior.shape[1]):
            acc += prior[k, j] * bs[j]
        delta[k] += acc
    return sse


@kernel()
def _fit_model(pts, x0, ps, lim, bs, out):
    """Project image points onto the model ``N(x0 + Ps·bs)``: estimate the similarity N,
    clamp the shape parameters, and map the model shape back. Writes ``bs`` and ``out``
    (which may be ``pts``); returns the largest coordinate move (px).

    N is the least-squares similarity of ``x0`` onto ``pts`` (complex form, no reflection).
    Because Ps is orthogonal to the similarity tangent at x0 this recovers N exactly for
    model shapes, so repeated projection is idempotent (fitting ``pts`` onto ``x0`` instead
    would shrink bs by a factor 1 − |Ps·bs|²/|x0 − mean|² at every step).
    """
    n = pts.shape[0]
    mpx = 0.0
    mpy = 0.0
    mqx = 0.0
    mqy = 0.0
    for i in range(n):
        mpx += pts[i, 0]
        mpy += pts[i, 1]
        mqx += x0[i, 0]
        mqy += x0[i, 1]
    mpx /= n
    mpy /= n
    mqx /= n
    mqy /= n
    a = 0.0
    b = 0.0
    var = 0.0
    for i in range(n):
        px = pts[i, 0] - mpx
        py = pts[i, 1] - mpy
        qx = x0[i, 0] - mqx
        qy = x0[i, 1] - mqy
        a += qx * px + qy * py
        b += qx * py - qy * px
        var += qx * qx + qy * qy
    # z = (a + ib) / var maps the centred reference shape onto the centred image points.
    za = a / var
    zb = b / var
    den = za * za + zb * zb
    ia = za / den
    ib = -zb / den
    ks = ps.shape[1]
    for k in range(ks):
        acc = 0.0
        for i in range(n):
            px = pts[i, 0] - mpx
            py = pts[i, 1] - mpy
            xr = ia * px - ib * py + mqx - x0[i, 0]
            yr = ib * px + ia * py + mqy - x0[i, 1]
            acc += ps[2 * i, k] * xr + ps[2 * i + 1, k] * yr
        bs[k] = min(max(acc, -lim[k]), lim[k])
    move = 0.0
    for i in range(n):
        xr = x0[i, 0] - mqx
        yr = x0[i, 1] - mqy
        for k in range(ks):
            xr += ps[2 * i, k] * bs[k]
            yr += ps[2 * i + 1, k] * bs[k]
        nx = za * xr - zb * yr + mpx
        ny = zb * xr + za * yr + mpy
        move = max(move, abs(nx - out[i, 0]), abs(ny - out[i, 1]))
        out[i, 0] = nx
        out[i, 1] = ny
    return move


@kernel()
def fit_model(pts, x0, ps, lim, bs, out):
    """Plain entry to :func:`_fit_model` (``out`` may be ``pts``)."""
    return _fit_model(pts, x0, ps, lim, bs, out)


@kernel()
def update_compositional(pts, delta, basis, aff, vt_ptr, vt_idx, x0, ps, lim, bs, tmp):
    """Inverse-compositional update by vertex composition (Matthews & Baker 2004, §4.1.2).

    The increment warp moves the reference vertices by ``basis · delta``; its first-order
    inverse moves them by ``−basis · delta``; composing with the current piecewise-affine warp
    maps each displaced vertex through the average linear part of the triangles around it.
    The new mesh is then projected onto the model. ``pts`` is updated in place.
    Returns the largest vertex move (px).
    """
    n = pts.shape[0]
    kp = basis.shape[1]
    for i in range(n):
        dx = 0.0
        dy = 0.0
        for k in range(kp):
            dx -= basis[2 * i, k] * delta[k]
            dy -= basis[2 * i + 1, k] * delta[k]
        l00 = 0.0
        l01 = 0.0
        l10 = 0.0
        l11 = 0.0
        for j in range(vt_ptr[i], vt_ptr[i + 1]):
            t = vt_idx[j]
            l00 += aff[t, 0, 0]
            l01 += aff[t, 0, 1]
            l10 += aff[t, 1, 0]
            l11 += aff[t, 1, 1]
        cnt = max(vt_ptr[i + 1] - vt_ptr[i], 1)
        tmp[i, 0] = pts[i, 0] + (l00 * dx + l01 * dy) / cnt
        tmp[i, 1] = pts[i, 1] + (l10 * dx + l11 * dy) / cnt
    return _fit_model(tmp, x0, ps, lim, bs, pts)


@kernel(inline="always")
def inside_box(pts, roi, w, h):
    """Whether the mesh still lies in the grey box ``roi`` of a ``w`` × ``h`` image (or the box
    reaches the image edge)."""
    x0, y0, x1, y1 = roi
    lo_x = pts[0, 0]
    lo_y = pts[0, 1]
    hi_x = lo_x
    hi_y = lo_y
    for i in range(1, pts.shape[0]):
        lo_x = min(lo_x, pts[i, 0])
        hi_x = max(hi_x, pts[i, 0])
        lo_y = min(lo_y, pts[i, 1])
        hi_y = max(hi_y, pts[i, 1])
    return ((lo_x >= x0 or x0 == 0) and (lo_y >= y0 or y0 == 0)
            and (hi_x <= x1 - 1 or x1 == w) and (hi_y <= y1 - 1 or y1 == h))


@kernel()
def fit_level(
    grey, box, ox, oy, sc, roi, w, h, pts, tris, tri_inv, aff, aff32, tri_idx, cols, rows, a0,
    mt, prior, basis, vt_ptr, vt_idx, x0, ps, lim, bs, err, delta, tmp, steps, tol, history,
    first,
):
    """Up to ``steps`` inverse-compositional Gauss–Newton steps at one level
    (:func:`iterate`, then :func:`update_compositional`), in one call: per step the residual
    RMS goes to ``history[first + i]``.

    Stops after a step that moves no vertex by ``tol`` px or more, or that takes the mesh out of
    the grey box ``roi`` of a ``w`` × ``h`` image (the caller converts a new box and goes on).
    Returns ``(steps taken, converged, left the box)``.
    """
    n = np.float64(tri_idx.shape[0])
    for i in range(steps):
        sse = iterate(grey, box, ox, oy, sc, pts, tris, tri_inv, aff, aff32, tri_idx, cols,
                      rows, a0, mt, prior, bs, err, delta)
        history[first + i] = np.sqrt(sse / n)
        move = update_compositional(pts, delta, basis, aff, vt_ptr, vt_idx, x0, ps, lim, bs, tmp)
        done = move < tol
        if not inside_box(pts, roi, w, h):
            return i + 1, done, True
        if done:
            return i + 1, True, False
    return steps, False, False


@kernel()
def grey_stats(tex, a0, wr, wg, wb, app_t, err, proj):
    """Projected-out residual of an RGB texture: grey error, its appearance coefficients.

    ``err = grey(tex) − a0``; ``proj = app_t @ err``. Returns Σ err².
    """
    sse = 0.0
    for p in range(tex.shape[0]):
        e = wr * tex[p, 0] + wg * tex[p, 1] + wb * tex[p, 2] - a0[p]
        err[p] = e
        sse += e * e
    matvec(app_t, err, app_t.shape[0], proj)
    return sse


@kernel(fastmath=True)
def texture_params(tex, g0, pg_t, diff, bg):
    """Per-channel texture parameters ``bg[c] = Pg[c]ᵀ (tex[:, c] − g0[:, c])``.

    ``pg_t`` is (3, Kg, P) with contiguous rows; ``diff`` a (P,) scratch buffer.
    """
    for c in range(3):
        for p in range(tex.shape[0]):
            diff[p] = tex[p, c] - g0[p, c]
        for k in range(pg_t.shape[1]):
            acc = np.float32(0.0)
            row = pg_t[c, k]
            for p in range(diff.shape[0]):
                acc += row[p] * diff[p]
            bg[c, k] = acc
