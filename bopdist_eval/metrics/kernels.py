"""Compiled loops (numba) of the pose distances of :mod:`bopdist_eval.metrics.pose_distances`.

The bounds' values that carry rounding allowances (vertex projections, pixel offsets, depth
ratios, hull displacements) are computed here in float32 exactly as the allowances assume: each
homogeneous coordinate or displacement a sum of products in float32, then one division or the
squared norm in float32. Everything else (the allowances themselves, the bounds from the
per-cluster values) is computed in float64, which is at least as accurate as the float32 the
allowances were made for. Per pose or pose pair one pass over the vertices with its values in
cache, instead of numpy's full-size temporaries and one call per operation. The exact MPD
(:func:`projective_distances`) is float64 throughout.

NaN: the element-wise loops replace it (0 / 0 for a vertex at depth 0) by inf, or -inf for a
depth, before any reduction. A vertex's pixel or depth is NaN or infinite only for a pose with a
vertex at depth <= 0 or a placeholder for an absurd pose, and such a pose has ``pixel_error``
inf, which makes every bound with it (0, inf).

Compiled on first use and cached (``cache=True``: numba keeps the machine code beside this file,
or in the user's cache folder where that is not writable); ``make install`` compiles them
(:func:`~bopdist_eval.metrics.pose_distances.compile_kernels`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_JIT = dict(nogil=True, cache=True, error_model="numpy", boundscheck=False)
_EPS32 = float(np.finfo(np.float32).eps)


@numba.njit(**_JIT)
def _low_high(values, start, stop):
    """(min, max) of values[start:stop] (float32, never NaN: the callers replace NaN by inf)."""
    low, high = np.float32(np.inf), np.float32(-np.inf)
    for v in range(start, stop):
        low, high = min(low, values[v]), max(high, values[v])
    return low, high


@numba.njit(**_JIT)
def project_poses(R, t, K, indices, slot, first, vertices_T, starts, vertex_scale, limit, pixels, depths, box_low,
                  box_high, pixel_error, depth_error):
    """Vertices under the poses R[p], t[p], p in ``indices`` not yet projected (slot[p] < 0), into
    storage rows first, first + 1, ... in order of first appearance (slot[p] set to the row), with
    the rounding bounds. Returns the number of poses projected.

    R (N, 3, 3), t (N, 3), K (3, 3) float64; vertices_T (4, V) float32 homogeneous vertices (last row
    1); starts (C,) int64 first vertex of each cluster; vertex_scale: max |vertex coordinate|;
    limit: the float32 safe range (``_FLOAT32_LIMIT``). For pose p and its row r,
    with h = [K R | K t] (x; 1) summed left to right in float32: pixels[r] (2, V) = (h_0 / h_2,
    h_1 / h_2), depths[r] (V,) = h_2, box_low / box_high[r] (2, C) per cluster the pixels' minima
    / maxima, and pixel_error[p] / depth_error[p] as documented in VertexProjections (an unsafe
    pose is projected with K t = 1000 K e_z as a placeholder and gets inf).
    """
    size, clusters = vertices_T.shape[1], len(starts)
    X, Y, Z, W = vertices_T[0], vertices_T[1], vertices_T[2], vertices_T[3]
    KR = np.empty((3, 3))
    Kt = np.empty(3)
    delta = np.empty(3)
    affine = np.empty((3, 4), dtype=np.float32)
    count = 0
    for k in range(len(indices)):
        p = indices[k]
        if slot[p] >= 0:
            continue
        r = first + count
        slot[p] = r
        count += 1
        row_sum_max, shift_max = 0.0, 0.0
        for i in range(3):
            for j in range(3):
                KR[i, j] = K[i, 0] * R[p, 0, j] + K[i, 1] * R[p, 1, j] + K[i, 2] * R[p, 2, j]
            Kt[i] = t[p, 0] * K[i, 0] + t[p, 1] * K[i, 1] + t[p, 2] * K[i, 2]
            row_sum_max = max(row_sum_max, abs(KR[i, 0]) + abs(KR[i, 1]) + abs(KR[i, 2]))
            shift_max = max(shift_max, abs(Kt[i]))
        # max() drops NaN: the sum of the entries keeps it (NaN or inf: not safe).
        total = KR.sum() + Kt.sum()
        safe = shift_max + row_sum_max * vertex_scale <= limit and math.isfinite(total)
        for i in range(3):
            if not safe:
                Kt[i] = 1000.0 * K[i, 2]
            for j in range(3):
                affine[i, j] = KR[i, j]
            affine[i, 3] = Kt[i]
            # Rounding of K R, K t, the vertices and the 4-term products: each homogeneous
            # coordinate is off by at most ~5 eps (sum_j |KR_ij| |x_j| + |Kt_i|); 8 eps is used.
            delta[i] = 8 * _EPS32 * ((abs(KR[i, 0]) + abs(KR[i, 1]) + abs(KR[i, 2])) * vertex_scale + abs(Kt[i]))
        a00, a01, a02, a03 = affine[0, 0], affine[0, 1], affine[0, 2], affine[0, 3]
        a10, a11, a12, a13 = affine[1, 0], affine[1, 1], affine[1, 2], affine[1, 3]
        a20, a21, a22, a23 = affine[2, 0], affine[2, 1], affine[2, 2], affine[2, 3]
        u, q, d = pixels[r, 0], pixels[r, 1], depths[r]
        inf = np.float32(np.inf)
        for v in range(size):  # element-wise: vectorised
            x, y, z, w = X[v], Y[v], Z[v], W[v]
            h2 = a20 * x + a21 * y + a22 * z + a23 * w
            pixel_u = (a00 * x + a01 * y + a02 * z + a03 * w) / h2
            pixel_q = (a10 * x + a11 * y + a12 * z + a13 * w) / h2
            # NaN (0 / 0: a vertex at depth 0) -> inf, a NaN depth -> -inf: the pose is unusable.
            d[v] = h2 if h2 == h2 else -inf
            u[v] = pixel_u if pixel_u == pixel_u else inf
            q[v] = pixel_q if pixel_q == pixel_q else inf
        lowest = np.float32(np.inf)
        largest = np.float32(0.0)
        for c in range(clusters):
            stop = starts[c + 1] if c + 1 < clusters else size
            low_u, high_u = _low_high(u, starts[c], stop)
            low_q, high_q = _low_high(q, starts[c], stop)
            lowest = min(lowest, _low_high(d, starts[c], stop)[0])
            box_low[r, 0, c], box_low[r, 1, c] = low_u, low_q
            box_high[r, 0, c], box_high[r, 1, c] = high_u, high_q
            largest = max(largest, -low_u, -low_q, high_u, high_q)
        depth_min = np.float64(lowest) - delta[2]
        scale = np.float64(largest) * (1 + 4 * _EPS32)  # max |pixel coordinate|
        if safe and depth_min > 0:
            pixel_error[p] = (max(delta[0], delta[1]) + scale * delta[2]) / depth_min + 2 * _EPS32 * scale
            depth_error[p] = delta[2] / depth_min + 2 * _EPS32
        else:
            pixel_error[p] = np.inf
            depth_error[p] = delta[2] / depth_min + 2 * _EPS32 if safe else np.inf
    return count


@numba.njit(**_JIT)
def projective_bounds(pixels_a, depths_a, box_low_a, box_high_a, pixel_error_a, depth_error_a, slots_a, rows,
                      pixels_b, depths_b, box_low_b, box_high_b, pixel_error_b, depth_error_b, slots_b, cols,
                      starts, usable, lower, upper):
    """MPD bounds of pose pairs from stored cluster-vertex projections (see projective_distance_bounds).

    Pair k: pose rows[k] of a (storage row slots_a[k]) and cols[k] of b (slots_b[k]). Per cluster,
    in float32: the largest squared pixel offset and the spread max / min of the depth ratios
    depth_b / depth_a; then in float64 the bounds and their rounding allowances. Writes lower[k],
    upper[k] ((0, inf) where they are not finite; upper inf unless ``usable``).
    """
    size, clusters = pixels_a.shape[2], len(starts)
    squared = np.empty(size, dtype=np.float32)
    ratio = np.empty(size, dtype=np.float32)
    inf = np.float32(np.inf)
    for k in range(len(slots_a)):
        sa, sb = slots_a[k], slots_b[k]
        ua, qa, da = pixels_a[sa, 0], pixels_a[sa, 1], depths_a[sa]
        ub, qb, db = pixels_b[sb, 0], pixels_b[sb, 1], depths_b[sb]
        for v in range(size):  # element-wise: vectorised
            du = ua[v] - ub[v]
            dq = qa[v] - qb[v]
            offset = du * du + dq * dq
            quotient = db[v] / da[v]
            squared[v] = offset if offset == offset else inf  # NaN: an unusable pose
            ratio[v] = quotient if quotient == quotient else inf
        bound, largest, worst_spread, worst_radius = -np.inf, -np.inf, -np.inf, -np.inf
        nan = False
        for c in range(clusters):
            stop = starts[c + 1] if c + 1 < clusters else size
            offset = _low_high(squared, starts[c], stop)[1]
            low, high = _low_high(ratio, starts[c], stop)
            offset_c = math.sqrt(np.float64(offset))
            spread = np.float64(high) / np.float64(low) - 1.0
            wa = np.float64(box_high_a[sa, 0, c]) - np.float64(box_low_a[sa, 0, c])
            ha = np.float64(box_high_a[sa, 1, c]) - np.float64(box_low_a[sa, 1, c])
            wb = np.float64(box_high_b[sb, 0, c]) - np.float64(box_low_b[sb, 0, c])
            hb = np.float64(box_high_b[sb, 1, c]) - np.float64(box_low_b[sb, 1, c])
            radius = 0.5 * min(math.sqrt(wa * wa + ha * ha), math.sqrt(wb * wb + hb * hb))
            value = offset_c + spread * radius
            if value != value or offset_c != offset_c or spread != spread or radius != radius:
                nan = True
            bound = max(bound, value)
            largest = max(largest, offset_c)
            worst_spread = max(worst_spread, spread)
            worst_radius = max(worst_radius, radius)
        # Rounding allowances (float32 values, real-arithmetic inequalities): the pixel offsets are
        # off by at most 1.5 (e_a + e_b) (2-D, sqrt(2) < 1.5), the depth ratios relatively by
        # d_a + d_b + eps, the remaining float32 operations relatively by ~1e-6.
        pixel = 1.5 * (pixel_error_a[rows[k]] + pixel_error_b[cols[k]])
        ratio_error = depth_error_a[rows[k]] + depth_error_b[cols[k]] + 4 * _EPS32
        allowance = pixel * (1 + worst_spread) + 3 * ratio_error * (1 + worst_spread) * worst_radius
        low_k = largest * (1 - 1e-6) - pixel
        up_k = bound * (1 + 1e-6) + allowance + 1e-9
        if nan or low_k != low_k or not math.isfinite(up_k):
            lower[k], upper[k] = 0.0, np.inf
        else:
            lower[k] = max(low_k, 0.0)
            upper[k] = up_k if usable else np.inf


@numba.njit(**_JIT)
def surface_bounds(R_a, t_a, R_b, t_b, vertices_T32, scale, limit, lower, upper):
    """MSD bounds of pose pairs from a float32 evaluation on the hull vertices (see surface_distance_bounds).

    R_a, R_b (K, 3, 3), t_a, t_b (K, 3) float64; vertices_T32 (3, V) float32; scale: max |vertex
    coordinate|; limit: the float32 safe range. Per pair the displacement (R_a - R_b) x + (t_a - t_b)
    of every vertex in float32 (a 3-term product sum, then the shift), its largest squared norm,
    and the bounds widened by the rounding allowance; a pair beyond the safe range gets (0, inf).
    """
    size = vertices_T32.shape[1]
    X, Y, Z = vertices_T32[0], vertices_T32[1], vertices_T32[2]
    squared = np.empty(size, dtype=np.float32)
    A = np.empty((3, 3))
    shift = np.empty(3)
    error = np.empty(3)
    for k in range(len(R_a)):
        row_sum_max, shift_max = 0.0, 0.0
        for i in range(3):
            for j in range(3):
                A[i, j] = R_a[k, i, j] - R_b[k, i, j]
            shift[i] = t_a[k, i] - t_b[k, i]
            row_sum = abs(A[i, 0]) + abs(A[i, 1]) + abs(A[i, 2])
            row_sum_max = max(row_sum_max, row_sum)
            shift_max = max(shift_max, abs(shift[i]))
            error[i] = 8 * _EPS32 * (row_sum * scale + abs(shift[i]))
        total = A.sum() + shift.sum()  # max() drops NaN, the sum keeps it
        if not (shift_max + row_sum_max * scale <= limit and math.isfinite(total)):
            lower[k], upper[k] = 0.0, np.inf
            continue
        a00, a01, a02 = np.float32(A[0, 0]), np.float32(A[0, 1]), np.float32(A[0, 2])
        a10, a11, a12 = np.float32(A[1, 0]), np.float32(A[1, 1]), np.float32(A[1, 2])
        a20, a21, a22 = np.float32(A[2, 0]), np.float32(A[2, 1]), np.float32(A[2, 2])
        s0, s1, s2 = np.float32(shift[0]), np.float32(shift[1]), np.float32(shift[2])
        for v in range(size):  # element-wise: vectorised
            x, y, z = X[v], Y[v], Z[v]
            o0 = (a00 * x + a01 * y + a02 * z) + s0
            o1 = (a10 * x + a11 * y + a12 * z) + s1
            o2 = (a20 * x + a21 * y + a22 * z) + s2
            squared[v] = o0 * o0 + o1 * o1 + o2 * o2
        largest = np.float32(-np.inf)
        for v in range(size):
            largest = max(largest, squared[v])
        value = math.sqrt(np.float64(largest))
        allowance = math.sqrt(error[0] * error[0] + error[1] * error[1] + error[2] * error[2])
        lower[k] = max(value * (1 - 1e-6) - allowance, 0.0)
        upper[k] = value * (1 + 1e-6) + allowance + 1e-12


@numba.njit(**_JIT)
def centred_float32(coords, centre, transposed):
    """Probe coordinates less their centre, in float32, and each pose's largest squared norm.

    coords (N, Q, D) float64 within the float32 safe range, centre (Q, D) float64. Returns
    (centred (N, Q, D), or (Q, D, N) when ``transposed``, float32; norms (N,) float64: max_q
    sum_d (coords - centre)^2, from the float64 differences).
    """
    n, probes, dims = coords.shape
    out = np.empty((probes, dims, n) if transposed else (n, probes, dims), dtype=np.float32)
    norms = np.empty(n)
    for i in range(n):
        largest = 0.0
        for q in range(probes):
            total = 0.0
            for d in range(dims):
                value = coords[i, q, d] - centre[q, d]
                total += value * value
                if transposed:
                    out[q, d, i] = value
                else:
                    out[i, q, d] = value
            largest = max(largest, total)
        norms[i] = largest
    return out, norms


@numba.njit(**_JIT)
def probe_bounds(coords_a, coords_b_T, norm_a, norm_b, out):
    """Lower bounds of a distance from probe coordinates: out[i, j] = sqrt(max(s - allowance, 0)).

    coords_a (N, Q, D) and coords_b_T (Q, D, M) float32 centred probe coordinates; s = max_q
    ||a_q - b_q||^2 with the differences and squares in float32; allowance = 16 eps32 (norm_a[i]
    + norm_b[j]) with norm_* the poses' largest squared probe norms (float64): the float32
    rounding of the coordinates (relative eps / 2 each), of the difference and of the squared
    sum changes s by at most ~10 eps (|a_q|^2 + |b_q|^2).
    """
    n, probes, dims = coords_a.shape
    m = coords_b_T.shape[2]
    squared = np.empty(m, dtype=np.float32)
    total = np.empty(m, dtype=np.float32)
    for i in range(n):
        squared[:] = 0.0
        for q in range(probes):
            total[:] = 0.0
            for d in range(dims):
                a = coords_a[i, q, d]
                b = coords_b_T[q, d]
                for j in range(m):  # element-wise over the poses of b: vectorised
                    diff = a - b[j]
                    total[j] += diff * diff
            for j in range(m):
                squared[j] = max(squared[j], total[j])
        for j in range(m):
            value = np.float64(squared[j]) - 16 * _EPS32 * (norm_a[i] + norm_b[j])
            out[i, j] = math.sqrt(value) if value > 0 else 0.0


@numba.njit(**_JIT)
def projective_distances(R_a, t_a, R_b, t_b, points_T, K, out):
    """MPD of pose pairs in float64: out[k] = max_x ||pi(K (R_a x + t_a)) - pi(K (R_b x + t_b))||.

    R_a, R_b (k, 3, 3), t_a, t_b (k, 3), points_T (3, P), K (k, 3, 3) (a camera per pair; a
    broadcast view for one camera) float64. Each homogeneous coordinate is (K R) x + K t, the
    pixel its ratio to the third; a pair whose value is not finite or NaN anywhere gets inf.
    """
    size = points_T.shape[1]
    X, Y, Z = points_T[0], points_T[1], points_T[2]
    squared = np.empty(size)
    A = np.empty((2, 3, 3))
    s = np.empty((2, 3))
    for k in range(len(R_a)):
        for pose in range(2):
            R = R_a[k] if pose == 0 else R_b[k]
            t = t_a[k] if pose == 0 else t_b[k]
            for i in range(3):
                for j in range(3):
                    A[pose, i, j] = K[k, i, 0] * R[0, j] + K[k, i, 1] * R[1, j] + K[k, i, 2] * R[2, j]
                s[pose, i] = K[k, i, 0] * t[0] + K[k, i, 1] * t[1] + K[k, i, 2] * t[2]
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = (A[0, 0, 0], A[0, 0, 1], A[0, 0, 2], A[0, 1, 0], A[0, 1, 1],
                                                       A[0, 1, 2], A[0, 2, 0], A[0, 2, 1], A[0, 2, 2])
        b00, b01, b02, b10, b11, b12, b20, b21, b22 = (A[1, 0, 0], A[1, 0, 1], A[1, 0, 2], A[1, 1, 0], A[1, 1, 1],
                                                       A[1, 1, 2], A[1, 2, 0], A[1, 2, 1], A[1, 2, 2])
        sa0, sa1, sa2, sb0, sb1, sb2 = s[0, 0], s[0, 1], s[0, 2], s[1, 0], s[1, 1], s[1, 2]
        for v in range(size):  # element-wise: vectorised
            x, y, z = X[v], Y[v], Z[v]
            za = a20 * x + a21 * y + a22 * z + sa2
            zb = b20 * x + b21 * y + b22 * z + sb2
            du = (a00 * x + a01 * y + a02 * z + sa0) / za - (b00 * x + b01 * y + b02 * z + sb0) / zb
            dv = (a10 * x + a11 * y + a12 * z + sa1) / za - (b10 * x + b11 * y + b12 * z + sb1) / zb
            squared[v] = du * du + dv * dv
        largest = 0.0
        bad = False
        for v in range(size):
            value = squared[v]
            if not value <= np.inf:  # NaN
                bad = True
            largest = max(largest, value)
        out[k] = np.inf if bad or not math.isfinite(largest) else math.sqrt(largest)


# -- The stage loop of NearestBins: which minima are still open, which pairs go one stage deeper --------------

@numba.njit(**_JIT)
def _normalised(raw, divide, factor):
    """A raw distance normalised as the reference does: raw / factor (divide) or factor * raw."""
    return raw / factor if divide else factor * raw


@numba.njit(**_JIT)
def _threshold_bin(raw, divide, factor, thresholds):
    """numpy.searchsorted(thresholds, normalised, side="right") (NaN: len(thresholds), as numpy sorts it last)."""
    value = _normalised(raw, divide, factor)
    if value != value:
        return len(thresholds)
    low, high = 0, len(thresholds)
    while low < high:
        middle = (low + high) // 2
        if thresholds[middle] <= value:
            low = middle + 1
        else:
            high = middle
    return low


@numba.njit(**_JIT)
def _min_nan(current, value):
    """numpy's minimum: NaN once either is NaN."""
    return value if (value < current or value != value) else current


@numba.njit(**_JIT)
def open_minima(lower, upper, divide, factor, thresholds, margin, row_up, col_up, open_rows, open_cols):
    """Row and column minima of the bounds (N, M) and whether each minimum's bin is still open.

    Writes row_up (N,) / col_up (M,) = the minima of upper (numpy's min: NaN propagates), and
    open_rows / open_cols: the bins of (min lower) (1 - margin) and (min upper) (1 + margin)
    differ. Returns whether any minimum is open.
    """
    N, M = lower.shape
    col_low = np.full(M, np.inf)
    col_up[:] = np.inf
    any_open = False
    for i in range(N):
        row_low, up = np.inf, np.inf
        for j in range(M):
            low_ij, up_ij = lower[i, j], upper[i, j]
            row_low, up = _min_nan(row_low, low_ij), _min_nan(up, up_ij)
            col_low[j], col_up[j] = _min_nan(col_low[j], low_ij), _min_nan(col_up[j], up_ij)
        row_up[i] = up
        open_rows[i] = (_threshold_bin(row_low * (1 - margin), divide, factor, thresholds)
                        != _threshold_bin(up * (1 + margin), divide, factor, thresholds))
        any_open |= open_rows[i]
    for j in range(M):
        open_cols[j] = (_threshold_bin(col_low[j] * (1 - margin), divide, factor, thresholds)
                        != _threshold_bin(col_up[j] * (1 + margin), divide, factor, thresholds))
        any_open |= open_cols[j]
    return any_open


@numba.njit(**_JIT)
def stage_pairs(lower, level, depth, argmin, open_rows, open_cols, row_up, col_up, divide, factor, largest, margin):
    """The pairs (rows, cols), in row-major order, that go to bound depth ``depth`` this stage.

    A pair qualifies when it is not yet at that depth (level < depth), its lower bound is not
    proven above the largest threshold (normalised lower < largest), and it may decide an open
    minimum: with ``argmin``, it holds the smallest lower bound (numpy's argmin: the first, or the
    first NaN) of an open row or column; otherwise its lower bound is below the upper bound of an
    open row or column minimum, times (1 + margin).
    """
    N, M = lower.shape
    best_col = np.full(N, -1, dtype=np.int64)
    best_row = np.full(M, -1, dtype=np.int64)
    if argmin:
        col_min = np.full(M, np.inf)
        for j in range(M):
            best_row[j] = 0
        for i in range(N):
            row_min, best = np.inf, 0
            row_nan = False
            for j in range(M):
                value = lower[i, j]
                if not row_nan and (value != value or value < row_min):
                    row_min, best, row_nan = value, j, value != value
                col_value = col_min[j]
                if col_value == col_value and (value != value or value < col_value):
                    col_min[j], best_row[j] = value, i
            if open_rows[i]:
                best_col[i] = best
        for j in range(M):
            if not open_cols[j]:
                best_row[j] = -1
    rows = np.empty(N * M, dtype=np.int64)
    cols = np.empty(N * M, dtype=np.int64)
    count = 0
    for i in range(N):
        row_limit = row_up[i] * (1 + margin)
        for j in range(M):
            if level[i, j] >= depth:
                continue
            value = lower[i, j]
            if not _normalised(value, divide, factor) < largest:
                continue
            if argmin:
                chosen = best_col[i] == j or best_row[j] == i
            else:
                chosen = (open_rows[i] and value < row_limit) or (open_cols[j] and value < col_up[j] * (1 + margin))
            if chosen:
                rows[count], cols[count] = i, j
                count += 1
    return rows[:count], cols[:count]


@numba.njit(**_JIT)
def apply_bounds(lower, upper, level, rows, cols, low, up, depth, exact):
    """Tighten the bounds of pairs (rows[k], cols[k]) with (low[k], up[k]) and set their level to depth.

    lower = maximum(lower, low), upper = minimum(upper, up) as numpy computes them (NaN propagates);
    ``exact``: both become the exact distance low[k].
    """
    for k in range(len(rows)):
        i, j = rows[k], cols[k]
        level[i, j] = depth
        if exact:
            lower[i, j] = upper[i, j] = low[k]
            continue
        a, b = lower[i, j], low[k]
        lower[i, j] = a if (a != a or a >= b) else b
        a, b = upper[i, j], up[k]
        upper[i, j] = a if (a != a or a <= b) else b
