"""The ladybug-rig projection by the stitcher's seam rule, per point, compiled (numba).

The per-point work of ``LadybugRigModel._project_by_owner`` (docs/conventions.md, "Camera seams"),
written once: for each point, the cameras that could own it (a bound on how far its image can move),
each one's image (lens mismatch, rotation mismatch, the stitcher's ray from its nominal centre onto the
sphere, the panorama pixel), whether the camera sees the point (within the view limit and on its sensor
through the layout's lens), and whether the image lands in that camera's region (of the cameras that see
the sphere point, the nearest axis from its stitch centre). The first owner in the layout's order is
returned; a point no camera owns takes the seeing camera whose image comes nearest its own region, and a
point no camera sees the nearest axis. Any number of cameras. Constants come from
``LadybugRigModel._kernel_constants``; the entry points are ``project_by_owner`` (room points) and
``regions`` (panorama directions: which camera owns each, and a camera's seam margin) and
``unproject`` (panorama pixels: the owning camera's ray).
"""
import math

import numpy as np
from numba import njit, prange

NOT_SEEN = -3.0
HALF_PI_LESS_ONE = 0.5 * math.pi - 1.0
BLOCK = 256   # points per parallel task: its per-camera scratch is allocated once


@njit(cache=True, error_model="numpy", inline="always")
def _lens(d0, d1, d2, k0, k1):
    """theta' = theta (1 + k0 + k1 theta^2) about the axis: the unit direction (x, y, z)."""
    rho = math.hypot(d0, d1)
    theta = math.atan2(rho, d2)
    tp = theta * (1.0 + k0 + k1 * theta * theta)
    if rho > 0.0:
        e0, e1 = d0 / rho, d1 / rho
    else:
        e0, e1 = 1.0, 0.0
    s = math.sin(tp)
    return s * e0, s * e1, math.cos(tp)


@njit(cache=True, error_model="numpy", inline="always")
def _camera_ray(x0, x1, x2, k, C, A, K0, K1):
    """The head-frame point x in camera k's nominal frame, d = A_k^T (x - c_k), through its lens mismatch."""
    a0, a1, a2 = x0 - C[k, 0], x1 - C[k, 1], x2 - C[k, 2]
    d0 = a0 * A[k, 0, 0] + a1 * A[k, 1, 0] + a2 * A[k, 2, 0]
    d1 = a0 * A[k, 0, 1] + a1 * A[k, 1, 1] + a2 * A[k, 2, 1]
    d2 = a0 * A[k, 0, 2] + a1 * A[k, 1, 2] + a2 * A[k, 2, 2]
    return _lens(d0, d1, d2, K0[k], K1[k])


@njit(cache=True, error_model="numpy")
def _through(x0, x1, x2, k, C, A, EA, K0, K1, B, rho, W, H):
    """Point x through camera k: the unit stitched direction S (3,) and its pixel (u, v)."""
    l0, l1, l2 = _camera_ray(x0, x1, x2, k, C, A, K0, K1)
    w0 = EA[k, 0, 0] * l0 + EA[k, 0, 1] * l1 + EA[k, 0, 2] * l2
    w1 = EA[k, 1, 0] * l0 + EA[k, 1, 1] * l1 + EA[k, 1, 2] * l2
    w2 = EA[k, 2, 0] * l0 + EA[k, 2, 1] * l1 + EA[k, 2, 2] * l2
    b0, b1, b2 = B[k, 0], B[k, 1], B[k, 2]
    beta = w0 * b0 + w1 * b1 + w2 * b2
    bb = b0 * b0 + b1 * b1 + b2 * b2
    t = math.sqrt(1.0 - rho * rho * (bb - beta * beta)) - rho * beta
    s0, s1, s2 = rho * b0 + t * w0, rho * b1 + t * w1, rho * b2 + t * w2
    lon = math.atan2(s0, s2)
    lat = math.atan2(s1, math.hypot(s0, s2))
    u = W * (lon / (2.0 * math.pi) + 0.5) - 0.5
    v = H * (lat / math.pi + 0.5) - 0.5
    return s0, s1, s2, u, v


@njit(cache=True, error_model="numpy")
def _cos_axis(x0, x1, x2, k, C, axis):
    a0, a1, a2 = x0 - C[k, 0], x1 - C[k, 1], x2 - C[k, 2]
    return (a0 * axis[k, 0] + a1 * axis[k, 1] + a2 * axis[k, 2]) / math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)


@njit(cache=True, error_model="numpy")
def _sees(x0, x1, x2, k, C, A, M, K0, K1, axis, focal, lens_k1, principal, sensor, surely_cos, view_cos):
    """Camera k sees the head-frame point x: within the view limit and on its sensor (through raw_from_head)."""
    c = _cos_axis(x0, x1, x2, k, C, axis)
    if not c > view_cos:
        return False
    if c >= surely_cos[k]:
        return True
    l0, l1, l2 = _camera_ray(x0, x1, x2, k, C, A, K0, K1)
    n0 = M[k, 0, 0] * l0 + M[k, 0, 1] * l1 + M[k, 0, 2] * l2
    n1 = M[k, 1, 0] * l0 + M[k, 1, 1] * l1 + M[k, 1, 2] * l2
    n2 = M[k, 2, 0] * l0 + M[k, 2, 1] * l1 + M[k, 2, 2] * l2
    radial = math.hypot(n0, n1)
    theta = math.atan2(radial, n2)
    r = focal[k] * (theta + lens_k1[k] * theta * theta * theta)
    if radial > 0.0:
        e0, e1 = n0 / radial, n1 / radial
    else:
        e0, e1 = 1.0, 0.0
    u = principal[k, 0] + r * e0
    v = principal[k, 1] + r * e1
    return u >= -0.5 and u <= sensor[k, 0] - 0.5 and v >= -0.5 and v <= sensor[k, 1] - 0.5


@njit(cache=True, error_model="numpy")
def _scores(s0, s1, s2, axis, rho_B, rho_B_axis, rho2_BB, out):
    """The seam score of every camera at the unit direction S: cos of the angle between its axis and
    S - rho B_k (the sphere point seen from its stitch origin)."""
    for j in range(axis.shape[0]):
        num = s0 * axis[j, 0] + s1 * axis[j, 1] + s2 * axis[j, 2] - rho_B_axis[j]
        den = math.sqrt(1.0 - 2.0 * (s0 * rho_B[j, 0] + s1 * rho_B[j, 1] + s2 * rho_B[j, 2]) + rho2_BB[j])
        out[j] = num / den


@njit(cache=True, error_model="numpy")
def _region_margin(s0, s1, s2, k, sc, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, focal, lens_k1,
                   principal, sensor, surely_cos, view_cos):
    """(owns, margin) of camera k at its stitched direction S: of the cameras that see S's sphere point,
    is k the nearest axis (the first of equals), and its score less the best other's (NOT_SEEN for one
    that does not see it). Where no camera sees the sphere point the nearest axis of all owns it."""
    n_cam = C.shape[0]
    _scores(s0, s1, s2, axis, rho_B, rho_B_axis, rho2_BB, sc)
    X0, X1, X2 = s0 / rho_far, s1 / rho_far, s2 / rho_far
    mine = sc[k] if _sees(X0, X1, X2, k, C, A, M, K0, K1, axis, focal, lens_k1, principal, sensor, surely_cos,
                          view_cos) else NOT_SEEN
    # the best other camera that sees it: the others by descending score (the first of equals first), the
    # first one that sees the sphere point (usually the first tried)
    other, first_other = NOT_SEEN, n_cam
    tried = 0
    while True:
        j_best, s_best = -1, -np.inf
        for j in range(n_cam):
            if j != k and not (tried >> j) & 1 and sc[j] > s_best:
                j_best, s_best = j, sc[j]
        if j_best < 0:
            break
        tried |= 1 << j_best
        if _sees(X0, X1, X2, j_best, C, A, M, K0, K1, axis, focal, lens_k1, principal, sensor, surely_cos, view_cos):
            other, first_other = s_best, j_best
            break
    if mine > NOT_SEEN:
        owns = mine > other or (mine == other and k < first_other)
    elif other > NOT_SEEN:
        owns = False
    else:   # nobody sees the sphere point: the nearest axis of all
        owns = True
        for j in range(n_cam):
            if sc[j] > sc[k] or (sc[j] == sc[k] and j < k):
                owns = False
    return owns, mine - other


@njit(cache=True, error_model="numpy", parallel=True)
def project_by_owner(p, count_owners, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB,
                     rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H):
    """(chosen (N,), q (N, 2), consistent (N,)) for head-frame points p (N, 3); consistent (exactly one
    camera owns the point) only if count_owners."""
    n, n_cam = p.shape[0], C.shape[0]
    chosen = np.empty(n, np.int64)
    q = np.empty((n, 2))
    consistent = np.zeros(n, np.bool_)
    b_norm = np.empty(n_cam)
    c_norm = np.empty(n_cam)
    for k in range(n_cam):
        b_norm[k] = math.sqrt(B[k, 0] ** 2 + B[k, 1] ** 2 + B[k, 2] ** 2)
        c_norm[k] = math.sqrt(C[k, 0] ** 2 + C[k, 1] ** 2 + C[k, 2] ** 2)
    lipschitz = 2.0 / max(1e-6, 1.0 - rho * b_norm.max())
    surely_angle = np.arccos(np.minimum(1.0, surely_cos))
    stitch = np.empty(n_cam)
    for k in range(n_cam):
        stitch[k] = math.asin(min(1.0, rho * b_norm[k]))
    for block in prange((n + BLOCK - 1) // BLOCK):
        # per-camera scratch, once per block of points (not per point, not (N, n_cam) arrays)
        cos, score, sc = np.empty(n_cam), np.empty(n_cam), np.empty(n_cam)
        reach, centre, theta = np.empty(n_cam), np.empty(n_cam), np.empty(n_cam)
        for i in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            x0, x1, x2 = p[i, 0], p[i, 1], p[i, 2]
            r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            nearest = 0
            for k in range(n_cam):
                cos[k] = _cos_axis(x0, x1, x2, k, C, axis)
                if cos[k] > cos[nearest]:
                    nearest = k
            # how far each camera's image of p can lie from p's direction (delta_k: its centre, rotation, lens
            # mismatch and stitch; bounds cheaper than the functions: asin(y) <= y + (pi/2 - 1) y^3, and theta
            # from the chord), and the seam scores move at most lipschitz / 2 per radian
            delta_max = 0.0
            for k in range(n_cam):
                y = min(1.0, c_norm[k] / r)
                centre[k] = y * (1.0 + HALF_PI_LESS_ONE * y * y)
                chord = math.sqrt(max(0.0, 2.0 - 2.0 * cos[k]))
                theta[k] = chord * (1.0 + 0.25 * HALF_PI_LESS_ONE * chord * chord)
                d = theta[k] * (theta[k] * theta[k] * abs(K1[k]) + abs(K0[k])) + centre[k] + rot_norm[k] + \
                    stitch[k]
                reach[k] = d
                delta_max = max(delta_max, d)
            # the common case, decided by the nearest camera alone: it surely sees p, its image S lies in its
            # region by more than any image of p through another camera can move (so at every such image it
            # still outscores every other camera), and it surely sees all their sphere points
            k = nearest
            if cos[k] >= surely_cos[k]:
                s0, s1, s2, u, v = _through(x0, x1, x2, k, C, A, EA, K0, K1, B, rho, W, H)
                _scores(s0, s1, s2, axis, rho_B, rho_B_axis, rho2_BB, sc)
                other = -np.inf
                for j in range(n_cam):
                    if j != k and sc[j] > other:
                        other = sc[j]
                move = delta_max + reach[k]
                if sc[k] - other > lipschitz * move and surely_angle[k] > 2.0 * move:
                    c_far = _cos_axis(s0 / rho_far, s1 / rho_far, s2 / rho_far, k, C, axis)
                    if c_far > math.cos(surely_angle[k] - 2.0 * move):
                        chosen[i], q[i, 0], q[i, 1], consistent[i] = k, u, v, True
                        continue
            # the general case: the cameras that could own p (within the bound of the best score of a camera
            # that surely sees every image of p), in the layout's order
            _scores(x0 / r, x1 / r, x2 / r, axis, rho_B, rho_B_axis, rho2_BB, score)
            best = -np.inf
            for k in range(n_cam):
                if theta[k] + 2.0 * delta_max + 2.0 * centre[k] < surely_angle[k] and score[k] > best:
                    best = score[k]
            owner_cam, owners = -1, 0
            for k in range(n_cam):
                if owner_cam >= 0 and not count_owners:
                    break                   # in the layout's order: the first owner is the one
                if not cos[k] > view_cos:
                    continue
                if k != nearest and best - score[k] > reach[k] * lipschitz + 1e-12:
                    continue
                if not _sees(x0, x1, x2, k, C, A, M, K0, K1, axis, focal, lens_k1, principal, sensor, surely_cos,
                             view_cos):
                    continue
                s0, s1, s2, u, v = _through(x0, x1, x2, k, C, A, EA, K0, K1, B, rho, W, H)
                owns, _ = _region_margin(s0, s1, s2, k, sc, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis,
                                         rho2_BB, focal, lens_k1, principal, sensor, surely_cos, view_cos)
                if owns:
                    owners += 1
                    if owner_cam < 0:
                        owner_cam, q[i, 0], q[i, 1] = k, u, v
            if owner_cam < 0:
                # a gap: of the cameras that see p, the one whose image comes nearest its own region; else
                # the nearest axis
                gap_margin = -np.inf
                for k in range(n_cam):
                    if not cos[k] > view_cos or not _sees(x0, x1, x2, k, C, A, M, K0, K1, axis, focal, lens_k1,
                                                             principal, sensor, surely_cos, view_cos):
                        continue
                    s0, s1, s2, u, v = _through(x0, x1, x2, k, C, A, EA, K0, K1, B, rho, W, H)
                    _, m = _region_margin(s0, s1, s2, k, sc, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis,
                                          rho2_BB, focal, lens_k1, principal, sensor, surely_cos, view_cos)
                    if m > gap_margin:
                        owner_cam, gap_margin, q[i, 0], q[i, 1] = k, m, u, v
                if owner_cam < 0:
                    s0, s1, s2, u, v = _through(x0, x1, x2, nearest, C, A, EA, K0, K1, B, rho, W, H)
                    owner_cam, q[i, 0], q[i, 1] = nearest, u, v
            chosen[i] = owner_cam
            consistent[i] = owners == 1
    return chosen, q, consistent


@njit(cache=True, error_model="numpy", inline="always")
def _owner_of_direction(s0, s1, s2, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, focal, lens_k1,
                        principal, sensor, surely_cos, view_cos, sc):
    """The camera whose region holds the unit stitched direction S: of the cameras that see its sphere
    point, the nearest axis (the first of equals); where none sees it, the nearest axis of all."""
    n_cam = C.shape[0]
    _scores(s0, s1, s2, axis, rho_B, rho_B_axis, rho2_BB, sc)
    X0, X1, X2 = s0 / rho_far, s1 / rho_far, s2 / rho_far
    nearest, tried = 0, 0
    for j in range(n_cam):
        if sc[j] > sc[nearest]:
            nearest = j
    while True:                     # the cameras by descending score, the first that sees the point
        j_best, s_best = -1, -np.inf
        for j in range(n_cam):
            if not (tried >> j) & 1 and sc[j] > s_best:
                j_best, s_best = j, sc[j]
        if j_best < 0:
            return nearest
        tried |= 1 << j_best
        if _sees(X0, X1, X2, j_best, C, A, M, K0, K1, axis, focal, lens_k1, principal, sensor, surely_cos, view_cos):
            return j_best


@njit(cache=True, error_model="numpy", parallel=True)
def unproject(q, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB, rot_norm, focal, lens_k1,
              principal, sensor, surely_cos, view_cos, W, H):
    """(owner (N,), origins (N, 3), unit directions (N, 3)) of panorama pixels q (N, 2), head frame: the
    owning camera's centre and the ray whose stitched image is the pixel (the lens mismatch inverted by
    Newton on theta' = theta (1 + k0 + k1 theta^2)). Arguments as project_by_owner's."""
    n, n_cam = q.shape[0], C.shape[0]
    owner = np.empty(n, np.int64)
    origins = np.empty((n, 3))
    dirs = np.empty((n, 3))
    for block in prange((n + BLOCK - 1) // BLOCK):
        sc = np.empty(n_cam)
        for i in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            lon = ((q[i, 0] + 0.5) / W - 0.5) * 2.0 * math.pi
            lat = ((q[i, 1] + 0.5) / H - 0.5) * math.pi
            s0, s1, s2 = math.cos(lat) * math.sin(lon), math.sin(lat), math.cos(lat) * math.cos(lon)
            k = _owner_of_direction(s0, s1, s2, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, focal,
                                    lens_k1, principal, sensor, surely_cos, view_cos, sc)
            owner[i] = k
            w0, w1, w2 = s0 - rho * B[k, 0], s1 - rho * B[k, 1], s2 - rho * B[k, 2]   # from the stitch origin
            d0 = EA[k, 0, 0] * w0 + EA[k, 1, 0] * w1 + EA[k, 2, 0] * w2                # (E A)^T w
            d1 = EA[k, 0, 1] * w0 + EA[k, 1, 1] * w1 + EA[k, 2, 1] * w2
            d2 = EA[k, 0, 2] * w0 + EA[k, 1, 2] * w1 + EA[k, 2, 2] * w2
            radial = math.hypot(d0, d1)
            tp = math.atan2(radial, d2)
            th = tp / (1.0 + K0[k])
            for _ in range(40):
                step = (th * (1.0 + K0[k] + K1[k] * th * th) - tp) / (1.0 + K0[k] + 3.0 * K1[k] * th * th)
                th -= step
                if abs(step) < 1e-15:
                    break
            if radial > 0.0:
                e0, e1 = d0 / radial, d1 / radial
            else:
                e0, e1 = 1.0, 0.0
            c0, c1, c2 = math.sin(th) * e0, math.sin(th) * e1, math.cos(th)
            for a in range(3):
                dirs[i, a] = A[k, a, 0] * c0 + A[k, a, 1] * c1 + A[k, a, 2] * c2
                origins[i, a] = C[k, a]
    return owner, origins, dirs


@njit(cache=True, error_model="numpy", parallel=True)
def regions(S, cams, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, focal, lens_k1, principal, sensor,
            surely_cos, view_cos):
    """For unit stitched directions S (N, 3): the camera whose region holds each (of the cameras that see
    its sphere point the nearest axis, the first of equals; where none sees it the nearest axis of all),
    and, where cams[i] >= 0, camera cams[i]'s seam margin there (its score less the best other's, as in
    project_by_owner; NaN where cams[i] < 0)."""
    n, n_cam = S.shape[0], C.shape[0]
    owner = np.empty(n, np.int64)
    margin = np.full(n, np.nan)
    for block in prange((n + BLOCK - 1) // BLOCK):
        sc = np.empty(n_cam)
        for i in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            s0, s1, s2 = S[i, 0], S[i, 1], S[i, 2]
            owner[i] = _owner_of_direction(s0, s1, s2, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB,
                                           focal, lens_k1, principal, sensor, surely_cos, view_cos, sc)
            if cams[i] >= 0:
                margin[i] = _region_margin(s0, s1, s2, cams[i], sc, C, A, M, K0, K1, axis, rho_far, rho_B,
                                           rho_B_axis, rho2_BB, focal, lens_k1, principal, sensor, surely_cos,
                                           view_cos)[1]
    return owner, margin


@njit(cache=True, error_model="numpy", parallel=True)
def point_jacobian(p, cams, C, A, EA, K0, K1, B, rho, W, H):
    """d(u, v)/d p_head (N, 2, 3) of head-frame points p (N, 3) through their cameras cams (N,): the chain
    of the lens mismatch, the rotation mismatch, the stitcher's sphere hit from its origin and the
    panorama's longitude and latitude (LadybugRigModel._through_camera's analytic jacobian, per point)."""
    n = p.shape[0]
    J = np.empty((n, 2, 3))
    for block in prange((n + BLOCK - 1) // BLOCK):
        Jl = np.empty((3, 3))
        M1 = np.empty((3, 3))
        for i in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            k = cams[i]
            a0, a1, a2 = p[i, 0] - C[k, 0], p[i, 1] - C[k, 1], p[i, 2] - C[k, 2]
            d = np.empty(3)
            for c in range(3):
                d[c] = a0 * A[k, 0, c] + a1 * A[k, 1, c] + a2 * A[k, 2, c]          # A^T (p - C)
            # the lens mismatch theta' = theta (1 + k0 + k1 theta^2) and its jacobian Jl = dd'/dd
            rho_d = math.hypot(d[0], d[1])
            r2 = rho_d * rho_d + d[2] * d[2]
            theta = math.atan2(rho_d, d[2])
            tp = theta * (1.0 + K0[k] + K1[k] * theta * theta)
            if rho_d > 0.0:
                e0, e1, inv = d[0] / rho_d, d[1] / rho_d, 1.0 / rho_d
            else:
                e0, e1, inv = 1.0, 0.0, 1.0
            st, ct = math.sin(tp), math.cos(tp)
            g = 1.0 + K0[k] + 3.0 * K1[k] * theta * theta
            dtp0, dtp1, dtp2 = g * d[2] / r2 * e0, g * d[2] / r2 * e1, -g * rho_d / r2
            dl0, dl1, dl2 = st * e0, st * e1, ct
            Jl[0, 0] = ct * e0 * dtp0 + st * (1.0 - e0 * e0) * inv
            Jl[0, 1] = ct * e0 * dtp1 - st * e0 * e1 * inv
            Jl[0, 2] = ct * e0 * dtp2
            Jl[1, 0] = ct * e1 * dtp0 - st * e1 * e0 * inv
            Jl[1, 1] = ct * e1 * dtp1 + st * (1.0 - e1 * e1) * inv
            Jl[1, 2] = ct * e1 * dtp2
            Jl[2, 0], Jl[2, 1], Jl[2, 2] = -st * dtp0, -st * dtp1, -st * dtp2
            # w = EA dl; dw/dp = EA Jl A^T
            w0 = EA[k, 0, 0] * dl0 + EA[k, 0, 1] * dl1 + EA[k, 0, 2] * dl2
            w1 = EA[k, 1, 0] * dl0 + EA[k, 1, 1] * dl1 + EA[k, 1, 2] * dl2
            w2 = EA[k, 2, 0] * dl0 + EA[k, 2, 1] * dl1 + EA[k, 2, 2] * dl2
            for r in range(3):
                for c in range(3):
                    M1[r, c] = EA[k, r, 0] * Jl[0, c] + EA[k, r, 1] * Jl[1, c] + EA[k, r, 2] * Jl[2, c]
            # the sphere hit S = rho B + t w, t = Q - rho beta, Q = sqrt(1 - rho^2 (|B|^2 - beta^2))
            b0, b1, b2 = B[k, 0], B[k, 1], B[k, 2]
            beta = w0 * b0 + w1 * b1 + w2 * b2
            bb = b0 * b0 + b1 * b1 + b2 * b2
            Q = math.sqrt(1.0 - rho * rho * (bb - beta * beta))
            t = Q - rho * beta
            dt_dbeta = -rho + rho * rho * beta / Q
            s0, s1, s2 = rho * b0 + t * w0, rho * b1 + t * w1, rho * b2 + t * w2
            # the panorama pixel of S
            hxz2 = s0 * s0 + s2 * s2
            hxz = math.sqrt(hxz2)
            rr = hxz2 + s1 * s1
            fu, fv = W / (2.0 * math.pi), H / math.pi
            P00, P01, P02 = fu * s2 / hxz2, 0.0, -fu * s0 / hxz2
            P10, P11, P12 = -fv * s0 * s1 / (hxz * rr), fv * hxz / rr, -fv * s2 * s1 / (hxz * rr)
            # dq/dw = P (t I + w (dt/dbeta B)^T), then times dw/dp
            pw0 = P00 * w0 + P01 * w1 + P02 * w2
            pw1 = P10 * w0 + P11 * w1 + P12 * w2
            Dw0 = (t * P00 + pw0 * dt_dbeta * b0, t * P01 + pw0 * dt_dbeta * b1, t * P02 + pw0 * dt_dbeta * b2)
            Dw1 = (t * P10 + pw1 * dt_dbeta * b0, t * P11 + pw1 * dt_dbeta * b1, t * P12 + pw1 * dt_dbeta * b2)
            for c in range(3):
                m0 = Dw0[0] * M1[0, c] + Dw0[1] * M1[1, c] + Dw0[2] * M1[2, c]    # d/d d
                m1 = Dw1[0] * M1[0, c] + Dw1[1] * M1[1, c] + Dw1[2] * M1[2, c]
                M1[0, c], M1[1, c] = m0, m1
            for c in range(3):                                                     # times A^T (d = A^T a)
                J[i, 0, c] = M1[0, 0] * A[k, c, 0] + M1[0, 1] * A[k, c, 1] + M1[0, 2] * A[k, c, 2]
                J[i, 1, c] = M1[1, 0] * A[k, c, 0] + M1[1, 1] * A[k, c, 1] + M1[1, 2] * A[k, c, 2]
    return J
