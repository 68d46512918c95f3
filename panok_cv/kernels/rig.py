"""The ladybug-rig projection by the stitcher's seam rule, per point, compiled (numba).

The per-point work of ``LadybugRigModel._project_by_owner`` (docs/conventions.md, "Camera seams"),
written once: for each point, the cameras that could own it (its owner cell's proof, docs/kernels.md
"Owner cells", or a bound on how far its image can move), each one's image (lens mismatch, rotation mismatch, the stitcher's ray from its nominal centre onto the
sphere, the panorama pixel), whether the camera sees the point (within the view limit and on its sensor
through the layout's lens), and whether the image lands in that camera's region (of the cameras that see
the sphere point, the nearest axis from its stitch centre). The first owner in the layout's order is
returned; a point no camera owns takes the seeing camera whose image comes nearest its own region, and a
point no camera sees the nearest axis. Any number of cameras. Constants come from
``LadybugRigModel._kernel_constants``; the entry points are ``project_by_owner`` (points and a pose),
``jacobians`` and ``project_through`` (points through given cameras), ``regions`` (panorama
directions: which camera owns each, and a camera's seam margin), ``unproject`` (panorama pixels: the
owning camera's ray), and ``owner_cells`` / ``direction_cells`` (the cells' proofs, built once a model).
"""
import math

import numpy as np

from .elementary import atan2, sincos
from . import pano
from .jit import helper, kernel, prefetch, scratch
from .pose import projectable
from .threads import run_blocks

NOT_SEEN = -3.0
HALF_PI_LESS_ONE = 0.5 * math.pi - 1.0
BLOCK = 256   # points per block: its steps run stage by stage over the block
SHARE_FROM = 15_000   # points: a smaller projection, jacobian or unprojection runs on one thread (measured:
                      # kernels/threads.py; developer session 23, medians of 31 interleaved repeats, ratios to
                      # cv2.fisheye.projectPoints, one thread against two: 10 000 points 0.56 against 0.57x,
                      # the pose jacobian 0.93 against 0.96x, and in earlier runs two threads' repeats bimodal
                      # there (medians 1.11 and 1.54x: a late second virtual processor); 20 000 points 0.65
                      # against 0.46x, the pose jacobian 1.02 against 0.73x)


# The steps of a point through camera k, each written once; _through composes them for one point, and
# project_by_owner runs them stage by stage over a block of points (independent transcendental calls in a
# loop of their own overlap in the processor: 1.5x faster than point by point).
@helper
def _to_camera(x0, x1, x2, k, C, A):
    """The head-frame point x in camera k's nominal frame, d = A_k^T (x - c_k)."""
    a0, a1, a2 = x0 - C[k, 0], x1 - C[k, 1], x2 - C[k, 2]
    return (a0 * A[k, 0, 0] + a1 * A[k, 1, 0] + a2 * A[k, 2, 0], a0 * A[k, 0, 1] + a1 * A[k, 1, 1] + a2 * A[k, 2, 1],
            a0 * A[k, 0, 2] + a1 * A[k, 1, 2] + a2 * A[k, 2, 2])


@kernel(inline="always")
def _bent(d0, d1, radial, theta, k0, k1):
    """The lens mismatch theta' = theta (1 + k0 + k1 theta^2) about the axis of the camera-frame direction d
    (radial = |d0, d1|, theta its angle off the axis): the unit direction (x, y, z)."""
    tp = theta * (1.0 + k0 + k1 * theta * theta)
    if radial > 0.0:
        e0, e1 = d0 / radial, d1 / radial
    else:
        e0, e1 = 1.0, 0.0
    s, c = sincos(tp)
    return s * e0, s * e1, c


@helper
def _stitched(l0, l1, l2, k, EA, B, rho):
    """The stitcher's ray w = E_k A_k l from camera k's nominal centre B_k onto the unit sphere (radius
    rho R = 1): S = rho B + t w, |S| = 1."""
    w0 = EA[k, 0, 0] * l0 + EA[k, 0, 1] * l1 + EA[k, 0, 2] * l2
    w1 = EA[k, 1, 0] * l0 + EA[k, 1, 1] * l1 + EA[k, 1, 2] * l2
    w2 = EA[k, 2, 0] * l0 + EA[k, 2, 1] * l1 + EA[k, 2, 2] * l2
    b0, b1, b2 = B[k, 0], B[k, 1], B[k, 2]
    beta = w0 * b0 + w1 * b1 + w2 * b2
    bb = b0 * b0 + b1 * b1 + b2 * b2
    t = math.sqrt(1.0 - rho * rho * (bb - beta * beta)) - rho * beta
    return rho * b0 + t * w0, rho * b1 + t * w1, rho * b2 + t * w2


@helper
def _camera_ray(x0, x1, x2, k, C, A, K0, K1):
    """The head-frame point x in camera k's nominal frame through its lens mismatch."""
    d0, d1, d2 = _to_camera(x0, x1, x2, k, C, A)
    radial = math.sqrt(d0 * d0 + d1 * d1)
    return _bent(d0, d1, radial, atan2(radial, d2), K0[k], K1[k])


@helper
def _through(x0, x1, x2, k, C, A, EA, K0, K1, B, rho, W, H):
    """Point x through camera k: the unit stitched direction S (3,) and its pixel (u, v)."""
    l0, l1, l2 = _camera_ray(x0, x1, x2, k, C, A, K0, K1)
    s0, s1, s2 = _stitched(l0, l1, l2, k, EA, B, rho)
    return (s0, s1, s2) + pano.pixel(s0, s1, s2, W, H)


@helper
def _cos_axis(x0, x1, x2, k, C, axis):
    a0, a1, a2 = x0 - C[k, 0], x1 - C[k, 1], x2 - C[k, 2]
    return (a0 * axis[k, 0] + a1 * axis[k, 1] + a2 * axis[k, 2]) / math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)


@helper
def _raw_pixel(x0, x1, x2, k, C, A, M, K0, K1, focal, lens_k1, principal):
    """Camera k's raw pixel (u, v) of the head-frame point x: its fitted geometry and lens mismatch, then
    the layout's nominal lens r = f (theta + k1 theta^3) (LadybugRigModel.raw_from_head, per point)."""
    l0, l1, l2 = _camera_ray(x0, x1, x2, k, C, A, K0, K1)
    n0 = M[k, 0, 0] * l0 + M[k, 0, 1] * l1 + M[k, 0, 2] * l2
    n1 = M[k, 1, 0] * l0 + M[k, 1, 1] * l1 + M[k, 1, 2] * l2
    n2 = M[k, 2, 0] * l0 + M[k, 2, 1] * l1 + M[k, 2, 2] * l2
    radial = math.sqrt(n0 * n0 + n1 * n1)
    theta = atan2(radial, n2)
    r = focal[k] * (theta + lens_k1[k] * theta * theta * theta)
    e0, e1 = (n0 / radial, n1 / radial) if radial > 0.0 else (1.0, 0.0)
    return principal[k, 0] + r * e0, principal[k, 1] + r * e1


@helper
def _sees(x0, x1, x2, k, C, A, M, K0, K1, axis, focal, lens_k1, principal, sensor, surely_cos, view_cos):
    """Camera k sees the head-frame point x: within the view limit and on its sensor (through raw_from_head)."""
    c = _cos_axis(x0, x1, x2, k, C, axis)
    if not c > view_cos[k]:
        return False
    if c >= surely_cos[k]:
        return True
    u, v = _raw_pixel(x0, x1, x2, k, C, A, M, K0, K1, focal, lens_k1, principal)
    return u >= -0.5 and u <= sensor[k, 0] - 0.5 and v >= -0.5 and v <= sensor[k, 1] - 0.5


@helper
def _scores(s0, s1, s2, axis, rho_B, rho_B_axis, rho2_BB, out):
    """The seam score of every camera at the unit direction S: cos of the angle between its axis and
    S - rho B_k (the sphere point seen from its stitch origin)."""
    for j in range(axis.shape[0]):
        num = s0 * axis[j, 0] + s1 * axis[j, 1] + s2 * axis[j, 2] - rho_B_axis[j]
        den = math.sqrt(1.0 - 2.0 * (s0 * rho_B[j, 0] + s1 * rho_B[j, 1] + s2 * rho_B[j, 2]) + rho2_BB[j])
        out[j] = num / den


@helper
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


@helper
def _camera_image(x0, x1, x2, k, image, sc, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB,
                  focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H):
    """Whether camera k sees the head-frame point x; where it does, image[k] holds (1, u, v, margin, owns):
    its pixel, its margin and whether its image lies in its region (_region_margin). Computed once per
    point: image[k, 0] NaN until then, 0 where k does not see x."""
    if image[k, 0] != image[k, 0]:
        image[k, 0] = 0.0
        if _sees(x0, x1, x2, k, C, A, M, K0, K1, axis, focal, lens_k1, principal, sensor, surely_cos, view_cos):
            s0, s1, s2, u, v = _through(x0, x1, x2, k, C, A, EA, K0, K1, B, rho, W, H)
            owns, margin = _region_margin(s0, s1, s2, k, sc, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis,
                                          rho2_BB, focal, lens_k1, principal, sensor, surely_cos, view_cos)
            image[k, 0], image[k, 1], image[k, 2], image[k, 3], image[k, 4] = 1.0, u, v, margin, 1.0 if owns else 0.0
    return image[k, 0] == 1.0


@kernel()
def _general_bounds(C, B, rho, surely_cos):
    """_project_general's per-camera bounds: the centres' distances |c_k|, the stitch's angle asin(rho |B_k|),
    the seam margins' change per radian of S (2 / (1 - rho max |B_k|)), the angle within which k surely sees."""
    n_cam = C.shape[0]
    c_norm, stitch, surely_angle = np.empty(n_cam), np.empty(n_cam), np.empty(n_cam)
    b_max = 0.0
    for k in range(n_cam):
        c_norm[k] = math.sqrt(C[k, 0] * C[k, 0] + C[k, 1] * C[k, 1] + C[k, 2] * C[k, 2])
        b = rho * math.sqrt(B[k, 0] * B[k, 0] + B[k, 1] * B[k, 1] + B[k, 2] * B[k, 2])
        b_max = max(b_max, b)
        stitch[k] = math.asin(min(1.0, b))
        surely_angle[k] = math.acos(min(1.0, surely_cos[k]))
    return c_norm, stitch, 2.0 / max(1e-6, 1.0 - b_max), surely_angle


@helper
def _project_general(x0, x1, x2, count_owners, known_gap, cos, score, sc, reach, centre, theta, image, c_norm,
                     stitch, lipschitz, surely_angle, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis,
                     rho2_BB, rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H):
    """(owner, u, v, consistent) of the head-frame point x by the seam rule, from its own bounds alone (the
    points the owner cells do not decide; scratch arrays over the cameras passed in: image (n_cam, 5) holds
    each camera's image once computed, _camera_image). known_gap: the caller has proven that no camera owns
    x (the owner cells' candidates), so only the gap's rule is left."""
    n_cam = C.shape[0]
    qu, qv = np.nan, np.nan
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
    owner_cam, owners = -1, 0
    for k in range(n_cam):
        image[k, 0] = np.nan       # not computed yet
    # the common case, decided by the nearest camera alone: it surely sees p, its image S lies in its
    # region by more than any image of p through another camera can move (so at every such image it
    # still outscores every other camera), and it surely sees all their sphere points
    k = nearest
    if not known_gap and cos[k] >= surely_cos[k]:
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
                return k, u, v, True
    if not known_gap:
        # the general case: the cameras that could own p (within the bound of the best score of a camera
        # that surely sees every image of p), in the layout's order
        _scores(x0 / r, x1 / r, x2 / r, axis, rho_B, rho_B_axis, rho2_BB, score)
        best = -np.inf
        for k in range(n_cam):
            if theta[k] + 2.0 * delta_max + 2.0 * centre[k] < surely_angle[k] and score[k] > best:
                best = score[k]
        for k in range(n_cam):
            if owner_cam >= 0 and not count_owners:
                break                   # in the layout's order: the first owner is the one
            if not cos[k] > view_cos[k]:
                continue
            if k != nearest and best - score[k] > reach[k] * lipschitz + 1e-12:
                continue
            if _camera_image(x0, x1, x2, k, image, sc, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B,
                             rho_B_axis, rho2_BB, focal, lens_k1, principal, sensor, surely_cos, view_cos, W,
                             H) and image[k, 4] == 1.0:
                owners += 1
                if owner_cam < 0:
                    owner_cam, qu, qv = k, image[k, 1], image[k, 2]
    if owner_cam < 0:
        # a gap: of the cameras that see p, the one whose image comes nearest its own region (each margin
        # computed once); else the nearest axis
        gap_margin = -np.inf
        for k in range(n_cam):
            if not cos[k] > view_cos[k]:
                continue
            if not _camera_image(x0, x1, x2, k, image, sc, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B,
                                 rho_B_axis, rho2_BB, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H):
                continue
            if image[k, 3] > gap_margin:
                owner_cam, gap_margin, qu, qv = k, image[k, 3], image[k, 1], image[k, 2]
        if owner_cam < 0:
            s0, s1, s2, u, v = _through(x0, x1, x2, nearest, C, A, EA, K0, K1, B, rho, W, H)
            owner_cam, qu, qv = nearest, u, v
    return owner_cam, qu, qv, owners == 1


@helper
def _through_pairs(x, pair_point, pair_cam, n_pairs, d, C, A, EA, K0, K1, B, rho, W, H):
    """_through for n_pairs (point, camera) pairs (head-frame points x[pair_point]), stage by stage:
    d[0:3, t] gets pair t's stitched direction S, d[3:5, t] its pixel (rows: each stage's loop runs over
    contiguous values; d[5:7] the camera's lens mismatch k0, k1)."""
    for t in range(n_pairs):
        i, k = pair_point[t], pair_cam[t]
        d[0, t], d[1, t], d[2, t] = _to_camera(x[i, 0], x[i, 1], x[i, 2], k, C, A)
        d[5, t], d[6, t] = K0[k], K1[k]      # gathered here: read through k in the lens's loop, it stays scalar
    for t in range(n_pairs):
        radial = math.sqrt(d[0, t] * d[0, t] + d[1, t] * d[1, t])
        d[3, t], d[4, t] = radial, atan2(radial, d[2, t])
    for t in range(n_pairs):
        d[0, t], d[1, t], d[2, t] = _bent(d[0, t], d[1, t], d[3, t], d[4, t], d[5, t], d[6, t])
    for t in range(n_pairs):
        d[0, t], d[1, t], d[2, t] = _stitched(d[0, t], d[1, t], d[2, t], pair_cam[t], EA, B, rho)
    for t in range(n_pairs):
        d[3, t] = pano.pixel_u(d[0, t], d[2, t], W)
    for t in range(n_pairs):
        d[4, t] = pano.pixel_v(d[0, t], d[1, t], d[2, t], H)


@kernel(nogil=True)
def _project_blocks(b0, b1, n, p, R, T, count_owners, F, sure_cam, sure_r, cand, cand_seen, cand_r, cand_gap,
                    blind_r, FD, dir_owner, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB,
                    rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H, chosen, q, consistent):
    """project_by_owner's work on its blocks b0 .. b1 - 1 (one thread's run, threads.run_blocks)."""
    n_cam = C.shape[0]
    c_norm, stitch, lipschitz, surely_angle = _general_bounds(C, B, rho, surely_cos)
    # scratch once per chunk of blocks (not per point, not (N, n_cam) arrays)
    cos, score, sc = np.empty(n_cam), np.empty(n_cam), np.empty(n_cam)
    reach, centre, theta = np.empty(n_cam), np.empty(n_cam), np.empty(n_cam)
    image = np.empty((n_cam, 5))              # _project_general's cameras' images of its point
    kind = np.empty(BLOCK, np.int8)          # 0: general, 1: sure, 2: candidates, 3: blind, 4: not projectable
    seen = np.empty(BLOCK, np.int64)         # candidates: the cameras that surely see the point
    level_of = np.empty(BLOCK, np.int64)     # candidates: the level of the cell's masks
    first = np.empty(BLOCK + 1, np.int64)    # point j's pairs: first[j] .. first[j + 1] - 1
    pair_point = np.empty(BLOCK * MAX_CANDIDATES, np.int64)
    pair_cam = np.empty(BLOCK * MAX_CANDIDATES, np.int64)
    d = scratch(7, BLOCK * MAX_CANDIDATES)   # _through_pairs' rows
    x = np.empty((BLOCK, 3))
    cell_of = np.empty(BLOCK, np.int64)
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        pb = p[lo:hi]                      # a view indexed from 0 (an index lo + j stays scalar)
        n_pairs = 0
        for j in range(hi - lo):           # the points in the head frame, their owner cells asked for at once
            for a in range(3):
                x[j, a] = R[a, 0] * pb[j, 0] + R[a, 1] * pb[j, 1] + R[a, 2] * pb[j, 2] + T[a]
            r2 = x[j, 0] * x[j, 0] + x[j, 1] * x[j, 1] + x[j, 2] * x[j, 2]
            cell_of[j] = -1                # no owner cell: no cells, or not a direction (the general rule)
            if not projectable(x[j, 0], x[j, 1], x[j, 2]):
                cell_of[j] = -2            # NaN (kernels.pose.projectable)
            elif F > 0 and r2 > 0.0:
                cell_of[j] = _cube_cell(x[j, 0], x[j, 1], x[j, 2], F)
                prefetch(sure_r, cell_of[j])
                prefetch(sure_cam, cell_of[j])
        for j in range(hi - lo):
            first[j], kind[j] = n_pairs, 0
            cell = cell_of[j]
            if cell < 0:
                kind[j] = 4 if cell == -2 else 0
                continue
            x0, x1, x2 = x[j, 0], x[j, 1], x[j, 2]
            r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            if r >= sure_r[cell]:          # one camera owns every point of the cell this far (or takes it)
                k = sure_cam[cell]
                kind[j], pair_point[n_pairs], pair_cam[n_pairs] = (1, j, k) if k >= 0 else (3, j, -2 - k)
                n_pairs += 1
                continue
            if r >= blind_r[cell]:         # no camera sees it: the axis nearest its direction from the centres
                nearest, best = 0, -np.inf
                for k in range(n_cam):
                    c = _cos_axis(x0, x1, x2, k, C, axis)
                    if c > best:
                        nearest, best = k, c
                kind[j], pair_point[n_pairs], pair_cam[n_pairs] = 3, j, nearest
                n_pairs += 1
                continue
            level = -1                     # the fewest candidates proven for points this far
            for lv in range(cand_r.shape[1]):
                if r >= cand_r[cell, lv]:
                    level = lv
            if level >= 0:                 # no camera outside the mask owns a point of the cell this far
                kind[j], seen[j], level_of[j] = 2, cand_seen[cell, level], level
                for k in range(n_cam):
                    if (cand[cell, level] >> k) & 1:
                        pair_point[n_pairs], pair_cam[n_pairs] = j, k
                        n_pairs += 1
        first[hi - lo] = n_pairs
        _through_pairs(x, pair_point, pair_cam, n_pairs, d, C, A, EA, K0, K1, B, rho, W, H)
        for j in range(hi - lo):
            i = lo + j
            x0, x1, x2 = x[j, 0], x[j, 1], x[j, 2]
            if kind[j] == 4:
                chosen[i], q[i, 0], q[i, 1], consistent[i] = -1, np.nan, np.nan, False
                continue
            if kind[j] == 1 or kind[j] == 3:
                t = first[j]
                chosen[i], q[i, 0], q[i, 1], consistent[i] = pair_cam[t], d[3, t], d[4, t], kind[j] == 1
                continue
            if kind[j] == 2:
                owner_cam, owners, sees = -1, 0, 0
                for t in range(first[j], first[j + 1]):
                    k = pair_cam[t]
                    if owner_cam >= 0 and not count_owners:
                        break
                    if not (seen[j] >> k) & 1 and not _sees(x0, x1, x2, k, C, A, M, K0, K1, axis, focal,
                                                            lens_k1, principal, sensor, surely_cos, view_cos):
                        continue
                    sees |= 1 << k
                    s0, s1, s2 = d[0, t], d[1, t], d[2, t]
                    o = dir_owner[_cube_cell(s0, s1, s2, FD)]
                    if o < 0:
                        o = _owner_of_direction(s0, s1, s2, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis,
                                                rho2_BB, focal, lens_k1, principal, sensor, surely_cos,
                                                view_cos, sc)
                    if o == k:
                        owners += 1
                        if owner_cam < 0:
                            owner_cam, q[i, 0], q[i, 1] = k, d[3, t], d[4, t]
                if owner_cam >= 0:
                    chosen[i], consistent[i] = owner_cam, owners == 1
                    continue
                # a gap (no camera outside the candidates owns the point either): the seeing candidate whose
                # image comes nearest its own region wins if it beats the cell's bound on the margins of the
                # cameras outside (the first of equals, as _project_general's gap rule)
                gap_cam, gap_margin, gap_t = -1, -np.inf, 0
                for t in range(first[j], first[j + 1]):
                    k = pair_cam[t]
                    if (sees >> k) & 1:
                        margin = _region_margin(d[0, t], d[1, t], d[2, t], k, sc, C, A, M, K0, K1, axis, rho_far,
                                                rho_B, rho_B_axis, rho2_BB, focal, lens_k1, principal, sensor,
                                                surely_cos, view_cos)[1]
                        if margin > gap_margin:
                            gap_cam, gap_margin, gap_t = k, margin, t
                if gap_cam >= 0 and gap_margin > cand_gap[_cube_cell(x0, x1, x2, F), level_of[j]]:
                    chosen[i], q[i, 0], q[i, 1], consistent[i] = gap_cam, d[3, gap_t], d[4, gap_t], False
                    continue
            # the rest; a candidates' point none of them owns is in a gap (no camera outside them owns it)
            chosen[i], q[i, 0], q[i, 1], consistent[i] = _project_general(
                x0, x1, x2, count_owners, kind[j] == 2, cos, score, sc, reach, centre, theta, image, c_norm, stitch,
                lipschitz, surely_angle, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB,
                rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H)


def project_by_owner(p, R, T, count_owners, F, sure_cam, sure_r, cand, cand_seen, cand_r, cand_gap, blind_r, FD,
                     dir_owner, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB, rot_norm, focal,
                     lens_k1, principal, sensor, surely_cos, view_cos, W, H):
    """(chosen (N,), q (N, 2), consistent (N,)) for points p (N, 3) whose head-frame points are R p + T
    (the pose: R (3, 3), T (3,)); consistent (exactly one camera owns the point) only if count_owners.
    F, sure_cam ... blind_r: the model's owner cells
    (``owner_cells``; F = 0: none), and FD, dir_owner its direction cells (``direction_cells``).

    Per block of BLOCK points: a point whose cell's sure tier holds at its distance goes through that
    camera; one whose cell proves a few candidates through each of them (the first in the layout's order
    that sees it and whose image lies in its own region owns it); these images stage by stage together
    (_through_pairs). The rest (and a candidates' point that none owns: a gap) by _project_general."""
    n = p.shape[0]
    chosen = np.empty(n, np.int64)
    q = np.empty((n, 2))
    consistent = np.zeros(n, np.bool_)
    run_blocks(_project_blocks, n, BLOCK, n, p, R, T, bool(count_owners), int(F), sure_cam, sure_r, cand, cand_seen,
               cand_r, cand_gap, blind_r, int(FD), dir_owner, C, A, EA, M, K0, K1, B, axis, float(rho),
               float(rho_far), rho_B, rho_B_axis, rho2_BB, rot_norm, focal, lens_k1, principal, sensor, surely_cos,
               view_cos, float(W), float(H), chosen, q, consistent, min_items=SHARE_FROM)
    return chosen, q, consistent


@helper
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


UNBENT_STEP = 1e-15      # rad: _unbent's Newton iterates until its step is below this
UNBENT_ITERATIONS = 40


@kernel(inline="always")
def _unbent_start(tp, k0, k1):
    """The lens mismatch inverted, its first part: theta with theta (1 + k0 + k1 theta^2) = tp from the
    series inverse x (1 - c x^2 + 3 c^2 x^4 - 12 c^3 x^6), x = tp / a, c = k1 / a, a = 1 + k0 (within 1e-3
    rad for |c x^2| <= 0.1), two Halley steps (cubic: below 1e-15 rad), one Newton step. Returns (theta,
    that step): done if the step is below UNBENT_STEP (as it is unless the start was poor), else
    _unbent_finish goes on. No early exit, so a loop of it vectorises."""
    a = 1.0 + k0
    x = tp / a
    cx2 = k1 / a * x * x
    th = x * (1.0 - cx2 * (1.0 - cx2 * (3.0 - 12.0 * cx2))) if abs(cx2) <= 0.1 else x
    for _ in range(2):
        f = th * (a + k1 * th * th) - tp
        g = a + 3.0 * k1 * th * th
        th -= 2.0 * f * g / (2.0 * g * g - 6.0 * f * k1 * th)
    step = (th * (a + k1 * th * th) - tp) / (a + 3.0 * k1 * th * th)
    return th - step, step


@kernel()
def _unbent_finish(th, step, tp, k0, k1):
    """_unbent_start's theta after Newton's steps until one is below UNBENT_STEP."""
    a = 1.0 + k0
    for _ in range(UNBENT_ITERATIONS - 1):
        if abs(step) < UNBENT_STEP:
            break
        step = (th * (a + k1 * th * th) - tp) / (a + 3.0 * k1 * th * th)
        th -= step
    return th


@kernel(nogil=True)
def _unproject_blocks(b0, b1, q, FD, dir_owner, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis,
                      rho2_BB, rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H, owner,
                      origins, dirs):
    """unproject's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n, n_cam = q.shape[0], C.shape[0]
    sc = np.empty(n_cam)
    # S or the camera-frame ray (3), |its xy|, theta, theta' (first the pixel's u), the last Newton step (first
    # its v), the camera's k0, k1
    d = scratch(9, BLOCK)
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        m = hi - lo
        # the block's rows as views, indexed from 0 (an index lo + j the compiler cannot prove
        # non-negative, and each access then checks it for wrapping: the loop stays unvectorised); the
        # pixels' columns into rows first (a loop on one column of the (m, 2) pixels did not vectorise)
        qb, ob, db, own = q[lo:hi], origins[lo:hi], dirs[lo:hi], owner[lo:hi]
        for j in range(m):
            d[5, j], d[6, j] = qb[j, 0], qb[j, 1]
        for j in range(m):                              # the pixel's unit direction S
            lat = ((d[6, j] + 0.5) / H - 0.5) * math.pi
            d[1, j], d[0, j] = sincos(lat)
        for j in range(m):
            lon = ((d[5, j] + 0.5) / W - 0.5) * 2.0 * math.pi
            s_lon, c_lon = sincos(lon)
            d[2, j] = d[0, j] * c_lon
            d[0, j] *= s_lon
        if FD > 0:                                      # its owner: the direction cell's, or decided here
            for j in range(m):
                own[j] = dir_owner[_cube_cell(d[0, j], d[1, j], d[2, j], FD)]
        else:
            own[:] = -1
        for j in range(m):
            if own[j] < 0:
                own[j] = _owner_of_direction(d[0, j], d[1, j], d[2, j], C, A, M, K0, K1, axis, rho_far, rho_B,
                                             rho_B_axis, rho2_BB, focal, lens_k1, principal, sensor, surely_cos,
                                             view_cos, sc)
        for j in range(m):                              # (E A)^T (S - rho B) in the camera frame
            k = own[j]
            s0, s1, s2 = d[0, j], d[1, j], d[2, j]
            w0, w1, w2 = s0 - rho * B[k, 0], s1 - rho * B[k, 1], s2 - rho * B[k, 2]
            d[0, j] = EA[k, 0, 0] * w0 + EA[k, 1, 0] * w1 + EA[k, 2, 0] * w2
            d[1, j] = EA[k, 0, 1] * w0 + EA[k, 1, 1] * w1 + EA[k, 2, 1] * w2
            d[2, j] = EA[k, 0, 2] * w0 + EA[k, 1, 2] * w1 + EA[k, 2, 2] * w2
            d[3, j] = math.sqrt(d[0, j] * d[0, j] + d[1, j] * d[1, j])
            d[7, j], d[8, j] = K0[k], K1[k]
        for j in range(m):
            d[4, j] = atan2(d[3, j], d[2, j])
        for j in range(m):                              # theta from theta' (_unbent_start, then the rare rest)
            d[5, j] = d[4, j]
            d[4, j], d[6, j] = _unbent_start(d[5, j], d[7, j], d[8, j])
        for j in range(m):
            if not abs(d[6, j]) < UNBENT_STEP:
                d[4, j] = _unbent_finish(d[4, j], d[6, j], d[5, j], d[7, j], d[8, j])
        for j in range(m):                              # the ray in the camera's nominal frame
            th, radial = d[4, j], d[3, j]
            e0, e1 = (d[0, j] / radial, d[1, j] / radial) if radial > 0.0 else (1.0, 0.0)
            s_th, d[2, j] = sincos(th)
            d[0, j], d[1, j] = s_th * e0, s_th * e1
        for j in range(m):                              # in the head frame, from the camera's centre
            k = own[j]
            c0, c1, c2 = d[0, j], d[1, j], d[2, j]
            ok = c0 == c0                               # a pixel not finite or beyond sincos's range: NaN
            for a in range(3):
                db[j, a] = A[k, a, 0] * c0 + A[k, a, 1] * c1 + A[k, a, 2] * c2
                ob[j, a] = C[k, a] if ok else np.nan


def unproject(q, FD, dir_owner, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB, rot_norm, focal,
              lens_k1, principal, sensor, surely_cos, view_cos, W, H):
    """(owner (N,), origins (N, 3), unit directions (N, 3)) of panorama pixels q (N, 2), head frame: the
    owning camera's centre and the ray whose stitched image is the pixel (the lens mismatch inverted,
    _unbent_start). FD, dir_owner: the direction cells (FD = 0: none); the rest as project_by_owner's. Stage by
    stage over blocks of pixels, as project_by_owner."""
    n = q.shape[0]
    owner = np.empty(n, np.int64)
    origins = np.empty((n, 3))
    dirs = np.empty((n, 3))
    run_blocks(_unproject_blocks, n, BLOCK, q, FD, dir_owner, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B,
               rho_B_axis, rho2_BB, rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H, owner,
               origins, dirs, min_items=SHARE_FROM)
    return owner, origins, dirs


@kernel(nogil=True)
def _regions_blocks(b0, b1, S, cams, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, focal, lens_k1,
                    principal, sensor, surely_cos, view_cos, owner, margin):
    """regions's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n, n_cam = S.shape[0], C.shape[0]
    for block in range(b0, b1):
        sc = np.empty(n_cam)
        for i in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            s0, s1, s2 = S[i, 0], S[i, 1], S[i, 2]
            owner[i] = _owner_of_direction(s0, s1, s2, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB,
                                           focal, lens_k1, principal, sensor, surely_cos, view_cos, sc)
            if cams[i] >= 0:
                margin[i] = _region_margin(s0, s1, s2, cams[i], sc, C, A, M, K0, K1, axis, rho_far, rho_B,
                                           rho_B_axis, rho2_BB, focal, lens_k1, principal, sensor, surely_cos,
                                           view_cos)[1]


def regions(S, cams, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, focal, lens_k1, principal, sensor,
            surely_cos, view_cos):
    """For unit stitched directions S (N, 3): the camera whose region holds each (of the cameras that see
    its sphere point the nearest axis, the first of equals; where none sees it the nearest axis of all),
    and, where cams[i] >= 0, camera cams[i]'s seam margin there (its score less the best other's, as in
    project_by_owner; NaN where cams[i] < 0)."""
    n = S.shape[0]
    owner = np.empty(n, np.int64)
    margin = np.full(n, np.nan)
    run_blocks(_regions_blocks, n, BLOCK, S, cams, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, focal,
               lens_k1, principal, sensor, surely_cos, view_cos, owner, margin)
    return owner, margin


@kernel(nogil=True)
def _project_through_blocks(b0, b1, p, R, T, cams, C, A, EA, K0, K1, B, rho, W, H, q):
    """project_through's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n = p.shape[0]
    for i in range(b0, b1):
        P0, P1, P2 = p[i, 0], p[i, 1], p[i, 2]
        x0 = R[0, 0] * P0 + R[0, 1] * P1 + R[0, 2] * P2 + T[0]
        x1 = R[1, 0] * P0 + R[1, 1] * P1 + R[1, 2] * P2 + T[1]
        x2 = R[2, 0] * P0 + R[2, 1] * P1 + R[2, 2] * P2 + T[2]
        _, _, _, u, v = _through(x0, x1, x2, max(cams[i], 0), C, A, EA, K0, K1, B, rho, W, H)
        ok = projectable(x0, x1, x2) and cams[i] >= 0
        q[i, 0], q[i, 1] = (u, v) if ok else (np.nan, np.nan)


def project_through(p, R, T, cams, C, A, EA, K0, K1, B, rho, W, H):
    """Pixels (N, 2) of points p (N, 3) (head frame R p + T) through their cameras cams (N,), whether or
    not these own them."""
    n = p.shape[0]
    q = np.empty((n, 2))
    run_blocks(_project_through_blocks, n, 1, p, R, T, cams, C, A, EA, K0, K1, B, rho, W, H, q)
    return q


# the columns of jacobians' camera part: d(u, v) / d(its rotation mismatch (3), its centre (3), its lens
# mismatch k0, k1 (2), its stitch origin B (3), the inverse stitching radius rho (1))
JAC_ROTATION, JAC_CENTRE, JAC_LENS, JAC_ORIGIN, JAC_RHO, JAC_CAMERA_COLUMNS = 0, 3, 6, 8, 11, 12


# Rows of jacobians' scratch (CHAIN_ROWS x BLOCK, one column a point). The chain's loop reads and writes
# this one array only, so the compiler vectorises it: what it reads is gathered into it first (the point's
# camera's constants among them), what the camera columns need after it is left in it.
CH_D, CH_RADIAL, CH_THETA, CH_BENT, CH_SIN, CH_COS = 0, 3, 4, 5, 6, 7   # A^T (x - C) (3), |its xy|, theta,
                                                                        # theta', its sin and cos
CH_K0, CH_K1, CH_EA, CH_B, CH_A, CH_P = 8, 9, 10, 19, 22, 31   # the camera's k0, k1, E A (9), B (3), A (9); p (3)
CH_J = 34                                                       # dq/d(rvec, tvec): row u (6), row v (6)
CH_DW, CH_W, CH_Q, CH_BETA, CH_PJ, CH_PW = 46, 52, 55, 56, 57, 62   # what the camera columns read
CHAIN_ROWS = 64


@kernel(nogil=True)
def _jacobians_blocks(b0, b1, p, R, T, dR, cams, C, A, EA, dEA, K0, K1, B, rho, W, H, intrinsics, J, Jc):
    """jacobians's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks), stage by stage
    over each block's points: the camera frame and the camera's constants (gathers), the angles, the
    chain (vectorised), the outputs, the camera columns."""
    n = p.shape[0]
    D = scratch(CHAIN_ROWS, BLOCK)
    valid = np.empty(BLOCK, np.bool_)       # a camera (cams >= 0) and a projectable point: else NaN rows
    fu, fv = W / (2.0 * math.pi), H / math.pi
    for block in range(b0, b1):
        lo, hi = block * BLOCK, min(n, (block + 1) * BLOCK)
        m = hi - lo
        pb, cb, Jb = p[lo:hi], cams[lo:hi], J[lo:hi]    # views indexed from 0 (an index lo + j stays scalar)
        for j in range(m):
            k = max(cb[j], 0)
            P0, P1, P2 = pb[j, 0], pb[j, 1], pb[j, 2]
            x0 = R[0, 0] * P0 + R[0, 1] * P1 + R[0, 2] * P2 + T[0]
            x1 = R[1, 0] * P0 + R[1, 1] * P1 + R[1, 2] * P2 + T[1]
            x2 = R[2, 0] * P0 + R[2, 1] * P1 + R[2, 2] * P2 + T[2]
            valid[j] = cb[j] >= 0 and projectable(x0, x1, x2)
            a0, a1, a2 = x0 - C[k, 0], x1 - C[k, 1], x2 - C[k, 2]
            for c in range(3):
                D[CH_D + c, j] = a0 * A[k, 0, c] + a1 * A[k, 1, c] + a2 * A[k, 2, c]          # A^T (p - C)
                D[CH_B + c, j], D[CH_P + c, j] = B[k, c], pb[j, c]
                for r in range(3):
                    D[CH_EA + 3 * r + c, j], D[CH_A + 3 * r + c, j] = EA[k, r, c], A[k, r, c]
            D[CH_K0, j], D[CH_K1, j] = K0[k], K1[k]
            D[CH_RADIAL, j] = math.sqrt(D[CH_D, j] * D[CH_D, j] + D[CH_D + 1, j] * D[CH_D + 1, j])
        for j in range(m):
            D[CH_THETA, j] = atan2(D[CH_RADIAL, j], D[CH_D + 2, j])
        for j in range(m):
            theta = D[CH_THETA, j]
            D[CH_BENT, j] = theta * (1.0 + D[CH_K0, j] + D[CH_K1, j] * theta * theta)
        for j in range(m):
            D[CH_SIN, j], D[CH_COS, j] = sincos(D[CH_BENT, j])
        for j in range(m):
            # the lens mismatch theta' = theta (1 + k0 + k1 theta^2) and its jacobian L = dd'/dd
            d0, d1, d2, rho_d, theta = D[CH_D, j], D[CH_D + 1, j], D[CH_D + 2, j], D[CH_RADIAL, j], D[CH_THETA, j]
            r2 = rho_d * rho_d + d2 * d2
            inv = 1.0 / rho_d if rho_d > 0.0 else 1.0
            e0 = d0 * inv if rho_d > 0.0 else 1.0
            e1 = d1 * inv if rho_d > 0.0 else 0.0
            st, ct = D[CH_SIN, j], D[CH_COS, j]
            g = 1.0 + D[CH_K0, j] + 3.0 * D[CH_K1, j] * theta * theta
            dtp0, dtp1, dtp2 = g * d2 / r2 * e0, g * d2 / r2 * e1, -g * rho_d / r2
            dl0, dl1, dl2 = st * e0, st * e1, ct
            L00 = ct * e0 * dtp0 + st * (1.0 - e0 * e0) * inv
            L01 = ct * e0 * dtp1 - st * e0 * e1 * inv
            L02 = ct * e0 * dtp2
            L10 = ct * e1 * dtp0 - st * e1 * e0 * inv
            L11 = ct * e1 * dtp1 + st * (1.0 - e1 * e1) * inv
            L12 = ct * e1 * dtp2
            L20, L21, L22 = -st * dtp0, -st * dtp1, -st * dtp2
            # w = E A dl; dw/dd = E A L (M)
            E00, E01, E02 = D[CH_EA, j], D[CH_EA + 1, j], D[CH_EA + 2, j]
            E10, E11, E12 = D[CH_EA + 3, j], D[CH_EA + 4, j], D[CH_EA + 5, j]
            E20, E21, E22 = D[CH_EA + 6, j], D[CH_EA + 7, j], D[CH_EA + 8, j]
            w0 = E00 * dl0 + E01 * dl1 + E02 * dl2
            w1 = E10 * dl0 + E11 * dl1 + E12 * dl2
            w2 = E20 * dl0 + E21 * dl1 + E22 * dl2
            M00, M01 = E00 * L00 + E01 * L10 + E02 * L20, E00 * L01 + E01 * L11 + E02 * L21
            M10, M11 = E10 * L00 + E11 * L10 + E12 * L20, E10 * L01 + E11 * L11 + E12 * L21
            M20, M21 = E20 * L00 + E21 * L10 + E22 * L20, E20 * L01 + E21 * L11 + E22 * L21
            M02, M12 = E00 * L02 + E01 * L12 + E02 * L22, E10 * L02 + E11 * L12 + E12 * L22
            M22 = E20 * L02 + E21 * L12 + E22 * L22
            # the sphere hit S = rho B + t w, t = Q - rho beta, Q = sqrt(1 - rho^2 (|B|^2 - beta^2))
            c0, c1, c2 = D[CH_B, j], D[CH_B + 1, j], D[CH_B + 2, j]
            beta = w0 * c0 + w1 * c1 + w2 * c2
            Q = math.sqrt(1.0 - rho * rho * (c0 * c0 + c1 * c1 + c2 * c2 - beta * beta))
            t = Q - rho * beta
            dt_dbeta = -rho + rho * rho * beta / Q
            s0, s1, s2 = rho * c0 + t * w0, rho * c1 + t * w1, rho * c2 + t * w2
            # the panorama pixel of S: its jacobian rows (P00, 0, P02), (P10, P11, P12)
            hxz2 = s0 * s0 + s2 * s2
            hxz = math.sqrt(hxz2)
            rr = hxz2 + s1 * s1
            P00, P02 = fu * s2 / hxz2, -fu * s0 / hxz2
            P10, P11, P12 = -fv * s0 * s1 / (hxz * rr), fv * hxz / rr, -fv * s2 * s1 / (hxz * rr)
            # dq/dw = P (t I + w (dt/dbeta B)^T) (rows u, v), then dq/dd = dq/dw M
            pw0 = P00 * w0 + P02 * w2
            pw1 = P10 * w0 + P11 * w1 + P12 * w2
            u0, u1, u2 = t * P00 + pw0 * dt_dbeta * c0, pw0 * dt_dbeta * c1, t * P02 + pw0 * dt_dbeta * c2
            v0, v1, v2 = t * P10 + pw1 * dt_dbeta * c0, t * P11 + pw1 * dt_dbeta * c1, t * P12 + pw1 * dt_dbeta * c2
            mu0, mu1 = u0 * M00 + u1 * M10 + u2 * M20, u0 * M01 + u1 * M11 + u2 * M21
            mv0, mv1 = v0 * M00 + v1 * M10 + v2 * M20, v0 * M01 + v1 * M11 + v2 * M21
            mu2, mv2 = u0 * M02 + u1 * M12 + u2 * M22, v0 * M02 + v1 * M12 + v2 * M22
            # dq/dtvec = dq/dp_head = dq/dd A^T; dq/drvec_c = dq/dp_head (dR_c p)
            P0, P1, P2 = D[CH_P, j], D[CH_P + 1, j], D[CH_P + 2, j]
            for c in range(3):
                a0, a1, a2 = D[CH_A + 3 * c, j], D[CH_A + 3 * c + 1, j], D[CH_A + 3 * c + 2, j]
                D[CH_J + 3 + c, j] = mu0 * a0 + mu1 * a1 + mu2 * a2
                D[CH_J + 9 + c, j] = mv0 * a0 + mv1 * a1 + mv2 * a2
            for c in range(3):
                r0 = dR[0, 0, c] * P0 + dR[0, 1, c] * P1 + dR[0, 2, c] * P2
                r1 = dR[1, 0, c] * P0 + dR[1, 1, c] * P1 + dR[1, 2, c] * P2
                r2 = dR[2, 0, c] * P0 + dR[2, 1, c] * P1 + dR[2, 2, c] * P2
                D[CH_J + c, j] = D[CH_J + 3, j] * r0 + D[CH_J + 4, j] * r1 + D[CH_J + 5, j] * r2
                D[CH_J + 6 + c, j] = D[CH_J + 9, j] * r0 + D[CH_J + 10, j] * r1 + D[CH_J + 11, j] * r2
            # what the camera columns need
            D[CH_DW, j], D[CH_DW + 1, j], D[CH_DW + 2, j] = u0, u1, u2
            D[CH_DW + 3, j], D[CH_DW + 4, j], D[CH_DW + 5, j] = v0, v1, v2
            D[CH_W, j], D[CH_W + 1, j], D[CH_W + 2, j] = w0, w1, w2
            D[CH_Q, j], D[CH_BETA, j] = Q, beta
            D[CH_PJ, j], D[CH_PJ + 1, j], D[CH_PJ + 2, j], D[CH_PJ + 3, j], D[CH_PJ + 4, j] = P00, P02, P10, P11, P12
            D[CH_PW, j], D[CH_PW + 1, j] = pw0, pw1
        for j in range(m):
            for c in range(6):
                Jb[j, 0, c] = D[CH_J + c, j] if valid[j] else np.nan
                Jb[j, 1, c] = D[CH_J + 6 + c, j] if valid[j] else np.nan
        if not intrinsics:
            continue
        # the camera columns, from what the chain left in the scratch: d(u, v) / d(rotation mismatch,
        # centre, lens k0 k1, stitch origin B, inverse radius) of point i's camera k
        for j in range(m):
            i, k = lo + j, max(cams[lo + j], 0)
            if not valid[j]:
                Jc[i] = np.nan
                continue
            rho_d, theta, st, ct = D[CH_RADIAL, j], D[CH_THETA, j], D[CH_SIN, j], D[CH_COS, j]
            e0 = D[CH_D, j] / rho_d if rho_d > 0.0 else 1.0
            e1 = D[CH_D + 1, j] / rho_d if rho_d > 0.0 else 0.0
            dl0, dl1, dl2 = st * e0, st * e1, ct
            u0, u1, u2 = D[CH_DW, j], D[CH_DW + 1, j], D[CH_DW + 2, j]
            v0, v1, v2 = D[CH_DW + 3, j], D[CH_DW + 4, j], D[CH_DW + 5, j]
            w0, w1, w2 = D[CH_W, j], D[CH_W + 1, j], D[CH_W + 2, j]
            Q, beta = D[CH_Q, j], D[CH_BETA, j]
            P00, P02, P10 = D[CH_PJ, j], D[CH_PJ + 1, j], D[CH_PJ + 2, j]
            P11, P12 = D[CH_PJ + 3, j], D[CH_PJ + 4, j]
            pw0, pw1 = D[CH_PW, j], D[CH_PW + 1, j]
            c0, c1, c2 = D[CH_B, j], D[CH_B + 1, j], D[CH_B + 2, j]
            # lens: dw/dk_j = E A (ct e, -st) dtheta'/dk_j, dtheta'/dk = (theta, theta^3)
            h0 = EA[k, 0, 0] * ct * e0 + EA[k, 0, 1] * ct * e1 - EA[k, 0, 2] * st
            h1 = EA[k, 1, 0] * ct * e0 + EA[k, 1, 1] * ct * e1 - EA[k, 1, 2] * st
            h2 = EA[k, 2, 0] * ct * e0 + EA[k, 2, 1] * ct * e1 - EA[k, 2, 2] * st
            dh0 = u0 * h0 + u1 * h1 + u2 * h2
            dh1 = v0 * h0 + v1 * h1 + v2 * h2
            Jc[i, 0, JAC_LENS], Jc[i, 1, JAC_LENS] = dh0 * theta, dh1 * theta
            Jc[i, 0, JAC_LENS + 1], Jc[i, 1, JAC_LENS + 1] = dh0 * theta ** 3, dh1 * theta ** 3
            for r in range(3):    # rotation mismatch: dw/dr_r = dEA_r dl
                x0 = dEA[k, 0, 0, r] * dl0 + dEA[k, 0, 1, r] * dl1 + dEA[k, 0, 2, r] * dl2
                x1 = dEA[k, 1, 0, r] * dl0 + dEA[k, 1, 1, r] * dl1 + dEA[k, 1, 2, r] * dl2
                x2 = dEA[k, 2, 0, r] * dl0 + dEA[k, 2, 1, r] * dl1 + dEA[k, 2, 2, r] * dl2
                Jc[i, 0, JAC_ROTATION + r] = u0 * x0 + u1 * x1 + u2 * x2
                Jc[i, 1, JAC_ROTATION + r] = v0 * x0 + v1 * x1 + v2 * x2
            # stitch origin: dS/dB = rho I + w dt/dB^T, dt/dB = -rho w + rho^2 / Q (beta w - B)
            db0 = -rho * w0 + rho * rho / Q * (beta * w0 - c0)
            db1 = -rho * w1 + rho * rho / Q * (beta * w1 - c1)
            db2 = -rho * w2 + rho * rho / Q * (beta * w2 - c2)
            Jc[i, 0, JAC_ORIGIN], Jc[i, 1, JAC_ORIGIN] = rho * P00 + pw0 * db0, rho * P10 + pw1 * db0
            Jc[i, 0, JAC_ORIGIN + 1], Jc[i, 1, JAC_ORIGIN + 1] = pw0 * db1, rho * P11 + pw1 * db1
            Jc[i, 0, JAC_ORIGIN + 2], Jc[i, 1, JAC_ORIGIN + 2] = rho * P02 + pw0 * db2, rho * P12 + pw1 * db2
            # inverse radius: dS/drho = B + w dt/drho, dt/drho = -beta - rho (|B|^2 - beta^2) / Q
            dt_drho = -beta - rho * (c0 * c0 + c1 * c1 + c2 * c2 - beta * beta) / Q
            Jc[i, 0, JAC_RHO] = P00 * c0 + P02 * c2 + pw0 * dt_drho
            Jc[i, 1, JAC_RHO] = P10 * c0 + P11 * c1 + P12 * c2 + pw1 * dt_drho
            for c in range(3):    # the camera's centre moves the ray's start: -dq/dp_head
                Jc[i, 0, JAC_CENTRE + c], Jc[i, 1, JAC_CENTRE + c] = -J[i, 0, 3 + c], -J[i, 1, 3 + c]


def jacobians(p, R, T, dR, cams, C, A, EA, dEA, K0, K1, B, rho, W, H, intrinsics):
    """(d(u, v)/d(rvec, tvec) (N, 2, 6), d(u, v)/d(camera) (N, 2, JAC_CAMERA_COLUMNS), or (0, 2, ...) when
    not intrinsics) of points p (N, 3) (head frame R p + T; dR (3, 3, 3), [i, j, k] = dR_ij / dr_k)
    through their cameras cams (N,): the chain of the lens mismatch, the rotation mismatch (dEA
    (n_cam, 3, 3, 3), [k, i, j, m] = d(E_k A_k)_ij / dr_m), the stitcher's sphere hit from its origin and
    the panorama's longitude and latitude, per point, then the pose. The camera columns are those of
    the point's own camera (the model places them)."""
    n = p.shape[0]
    J = np.empty((n, 2, 6))
    Jc = np.empty((n if intrinsics else 0, 2, JAC_CAMERA_COLUMNS))
    run_blocks(_jacobians_blocks, n, BLOCK, p, R, T, dR, cams, C, A, EA, dEA, K0, K1, B, rho, W, H, intrinsics, J, Jc,
               min_items=SHARE_FROM)
    return J, Jc


@kernel(nogil=True)
def _full_jacobian_blocks(b0, b1, J, Jc, cams, per_camera, scale_column, rho_column, nominal_centres, out):
    """full_jacobian's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n = J.shape[0]
    for block in range(b0, b1):
        for i in range(block * BLOCK, min(n, (block + 1) * BLOCK)):
            k = cams[i]
            for r in range(2):
                row = out[i, r]
                if k < 0:
                    row[:] = np.nan
                    continue
                row[:] = 0.0
                for c in range(6):
                    row[c] = J[i, r, c]
                for c in range(per_camera):
                    row[6 + per_camera * k + c] = Jc[i, r, c]
                moves = 0.0
                for c in range(3):
                    moves += (Jc[i, r, JAC_CENTRE + c] + Jc[i, r, JAC_ORIGIN + c]) * nominal_centres[k, c]
                row[6 + scale_column] = moves
                row[6 + rho_column] = Jc[i, r, JAC_RHO]


def full_jacobian(J, Jc, cams, per_camera, scale_column, rho_column, nominal_centres, n_intrinsics):
    """d(u, v)/d(rvec, tvec, intrinsics) (N, 2, 6 + n_intrinsics) from jacobians' two answers: the pose's
    columns, then each point's camera's first per_camera columns (rotation, centre, lens: the model's
    per-camera parameters, in that order, camera k's at per_camera k), the head scale's (scale_column:
    the centre's and the stitch origin's columns along the camera's nominal centre, which the scale
    multiplies) and the inverse radius' (rho_column); zeros elsewhere, NaN rows where cams < 0."""
    out = np.empty((J.shape[0], 2, 6 + n_intrinsics))
    run_blocks(_full_jacobian_blocks, J.shape[0], BLOCK, J, Jc, cams, per_camera, scale_column, rho_column,
               nominal_centres, out)
    return out


# ---- owner cells: which cameras can own the points of a cube-map cell of directions, proven per cell ----
CELL_SAFETY = 1e-9   # rad and score units added to every bound of the cell proofs (rounding)
MAX_CANDIDATES = 4   # the most cameras of a cell's candidate masks (their levels: at most 4, 3, 2, 1)
MAX_CELL_CAMERAS = 63   # the candidate masks' bits (and sure_cam's int8: -2 - k for k < 63)


@kernel(inline="always")
def _cube_cell(d0, d1, d2, F):
    """The cube-map cell (F x F per face, 6 faces) holding the direction d (any length > 0): the face of
    its largest component, then the gnomonic coordinates of the other two."""
    a0, a1, a2 = abs(d0), abs(d1), abs(d2)
    if a0 >= a1 and a0 >= a2:
        face, m, s, t = (0 if d0 > 0 else 1), a0, d1, d2
    elif a1 >= a2:
        face, m, s, t = (2 if d1 > 0 else 3), a1, d0, d2
    else:
        face, m, s, t = (4 if d2 > 0 else 5), a2, d0, d1
    i = min(max(int((s / m + 1.0) * 0.5 * F), 0), F - 1)
    j = min(max(int((t / m + 1.0) * 0.5 * F), 0), F - 1)
    return (face * F + i) * F + j


@kernel(inline="always")
def _face_direction(face, s, t):
    """The unit direction of gnomonic coordinates (s, t) on a cube face (_cube_cell's numbering)."""
    if face < 2:
        x0, x1, x2 = (1.0 if face == 0 else -1.0), s, t
    elif face < 4:
        x0, x1, x2 = s, (1.0 if face == 2 else -1.0), t
    else:
        x0, x1, x2 = s, t, (1.0 if face == 4 else -1.0)
    n = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    return x0 / n, x1 / n, x2 / n


@kernel(inline="always")
def _angle(a0, a1, a2, b0, b1, b2):
    """The angle between two directions (atan2 of cross and dot: accurate at every angle)."""
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return atan2(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), a0 * b0 + a1 * b1 + a2 * b2)


@helper
def _cell_cap(cell, F):
    """(centre direction, angular radius) of a cap holding the whole cube cell: the direction of the cell's
    middle and the largest angle to its corners (a cell is a convex spherical quadrilateral)."""
    face, rest = cell // (F * F), cell % (F * F)
    i, j = rest // F, rest % F
    h = 2.0 / F
    c0, c1, c2 = _face_direction(face, -1.0 + (i + 0.5) * h, -1.0 + (j + 0.5) * h)
    eps = 0.0
    for di in range(2):
        for dj in range(2):
            e0, e1, e2 = _face_direction(face, -1.0 + (i + di) * h, -1.0 + (j + dj) * h)
            eps = max(eps, _angle(c0, c1, c2, e0, e1, e2))
    return c0, c1, c2, eps + CELL_SAFETY


@kernel()
def _lens_lipschitz(theta_max, k0, k1):
    """How much the lens mismatch theta' = theta (1 + k0 + k1 theta^2) can stretch angles between directions
    within theta_max of the axis (inf beyond 2.8 rad): radially |1 + k0 + 3 k1 theta^2|, across
    sin(theta') / sin(theta) <= 1 + |theta cot theta| |k0 + k1 theta^2| (|theta cot theta| <= 1 to pi/2,
    increasing beyond)."""
    if theta_max > 2.8:
        return np.inf
    radial = 1.0 + abs(k0) + 3.0 * abs(k1) * theta_max * theta_max
    tc = 1.0 if theta_max <= 0.5 * math.pi else max(1.0, abs(theta_max / math.tan(theta_max)))
    return max(radial, 1.0 + tc * (abs(k0) + abs(k1) * theta_max * theta_max))


@kernel()
def _margin_lipschitz(axis, rho_B):
    """(n_cam, n_cam): L[j, m] bounds how fast the seam margin score_j - score_m changes per radian of the
    unit stitched direction S (docs/kernels.md, "Owner cells"): min(|a_j - a_m| + e_j + e_m, 2 / (1 - b)),
    e_k = b_k / (1 - b_k) + 2 asin(b_k), b_k = |rho B_k| (unit axes a_k)."""
    n_cam = axis.shape[0]
    b, e = np.empty(n_cam), np.empty(n_cam)
    for k in range(n_cam):
        b[k] = min(1.0 - 1e-6, math.sqrt(rho_B[k, 0] ** 2 + rho_B[k, 1] ** 2 + rho_B[k, 2] ** 2))
        e[k] = b[k] / (1.0 - b[k]) + 2.0 * math.asin(b[k])
    L = np.empty((n_cam, n_cam))
    for j in range(n_cam):
        for m in range(n_cam):
            gap = math.sqrt((axis[j, 0] - axis[m, 0]) ** 2 + (axis[j, 1] - axis[m, 1]) ** 2 +
                            (axis[j, 2] - axis[m, 2]) ** 2)
            L[j, m] = min(gap + e[j] + e[m], 1.0 / (1.0 - b[j]) + 1.0 / (1.0 - b[m]))
    return L



@kernel()
def _proof_bounds(C, axis, rho_B, rho_far, surely_cos, view_cos):
    """The per-camera bounds the cell and cap proofs share: |c_k|; the sphere hit's stretch of angles
    (1 + b) / sqrt(1 - b^2), b = |rho B_k|; gfar_k, which turns an angle of S into one seen from c_k at the
    far sphere; the angles within which k surely sees and beyond which it sees nothing; the margins' rates
    (_margin_lipschitz)."""
    n_cam = C.shape[0]
    c_norm, l_hit, gfar, surely_angle = np.empty(n_cam), np.empty(n_cam), np.empty(n_cam), np.empty(n_cam)
    view_angle = np.arccos(view_cos)
    for k in range(n_cam):
        c_norm[k] = math.sqrt(C[k, 0] ** 2 + C[k, 1] ** 2 + C[k, 2] ** 2)
        b = math.sqrt(rho_B[k, 0] ** 2 + rho_B[k, 1] ** 2 + rho_B[k, 2] ** 2)
        l_hit[k] = (1.0 + b) / math.sqrt(max(1e-12, 1.0 - b * b))
        gfar[k] = 1.0 / max(1e-12, 1.0 - rho_far * c_norm[k])
        surely_angle[k] = min(math.acos(min(1.0, surely_cos[k])), view_angle[k])
    return c_norm, l_hit, gfar, surely_angle, view_angle, _margin_lipschitz(axis, rho_B)

SEES, MISSES, UNSURE, UNKNOWN = 1, -1, 0, 2


@helper
def _sight_cap(x0, x1, x2, rad, k, C, A, M, K0, K1, axis, rot_norm, focal, lens_k1, principal, sensor,
               surely_angle, view_angle):
    """SEES: camera k sees (as _sees) every point whose direction from its centre lies within rad of the
    point x's; MISSES: none of them; else UNSURE. Decided by the view limit, the inscribed circle, or k's raw
    image of x far enough inside (outside) its sensor for the raw projection's stretch over rad (the lens
    mismatch, then the nominal fisheye r = f (t + k1 t^3): f max(1 + 3 |k1| t^2, (t + |k1| t^3) / sin t)
    per radian)."""
    a = _angle(x0 - C[k, 0], x1 - C[k, 1], x2 - C[k, 2], axis[k, 0], axis[k, 1], axis[k, 2])
    t_max = a + rad + CELL_SAFETY
    if a - rad - CELL_SAFETY > view_angle[k]:
        return MISSES
    if t_max < surely_angle[k]:
        return SEES
    tn = t_max * (1.0 + abs(K0[k]) + abs(K1[k]) * t_max * t_max) + rot_norm[k]   # the bent ray's angle, at most
    if tn > 2.8:
        return UNSURE
    u, v = _raw_pixel(x0, x1, x2, k, C, A, M, K0, K1, focal, lens_k1, principal)
    margin = min(min(u + 0.5, sensor[k, 0] - 0.5 - u), min(v + 0.5, sensor[k, 1] - 0.5 - v))
    k1 = abs(lens_k1[k])
    stretch = focal[k] * max(1.0 + 3.0 * k1 * tn * tn, (tn + k1 * tn ** 3) / math.sin(tn) if tn > 0.0 else 1.0)
    move = _lens_lipschitz(t_max, K0[k], K1[k]) * stretch * rad + 1e-6
    if margin > move and t_max < view_angle[k]:
        return SEES
    if margin < -move:
        return MISSES
    return UNSURE


@helper
def _outscored(j, sc, reach, X0, X1, X2, L, gfar, C, A, M, K0, K1, axis, rot_norm, focal, lens_k1, principal, sensor,
               surely_angle, view_angle):
    """Camera j's image S_j of some points lies within reach of S (its far sphere point X), the seam scores
    at S being sc: the least bound on j's seam margin at those images, over the cameras m that surely see
    the sphere points within reach of S and outscore j there by more than the margin can move (so j owns
    none of the points): score_j - score_m + L[j, m] reach; inf if no camera does."""
    bound = np.inf
    for m in range(sc.shape[0]):
        lead = sc[m] - sc[j]
        slack = L[j, m] * reach + CELL_SAFETY
        if m != j and lead > slack and slack - lead < bound and \
                _sight_cap(X0, X1, X2, reach * gfar[m], m, C, A, M, K0, K1, axis, rot_norm, focal, lens_k1, principal,
                           sensor, surely_angle, view_angle) == SEES:
            bound = slack - lead
    return bound


@kernel(nogil=True)
def _owner_cells_blocks(b0, b1, F, depths, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB,
                        rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H, sure_cam, sure_r,
                        cand, cand_seen, cand_r, cand_gap, blind_r):
    """owner_cells's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n_cell, n_cam = 6 * F * F, C.shape[0]
    # small types (the sure tier's two arrays stay in a core's cache: 5 bytes a cell); the depths are exact
    # in float32 (LadybugRigModel.CELL_DEPTHS), so a comparison with them is the proof's
    c_norm, l_hit, gfar, surely_angle, view_angle, L = _proof_bounds(C, axis, rho_B, rho_far, surely_cos, view_cos)
    far = 1e12
    for cell in range(b0, b1):
        c0, c1, c2, eps = _cell_cap(cell, F)
        sc = np.empty(n_cam)
        # each camera's image S_j of the cell's far centre and the scores there
        theta_c = np.empty(n_cam)
        score_at = np.empty((n_cam, n_cam))
        S = np.empty((n_cam, 3))
        for j in range(n_cam):
            theta_c[j] = _angle(c0, c1, c2, axis[j, 0], axis[j, 1], axis[j, 2])
            S[j, 0], S[j, 1], S[j, 2], _, _ = _through(c0 * far, c1 * far, c2 * far, j, C, A, EA, K0, K1, B, rho,
                                                       W, H)
            _scores(S[j, 0], S[j, 1], S[j, 2], axis, rho_B, rho_B_axis, rho2_BB, sc)
            for m in range(n_cam):
                score_at[j, m] = sc[m]
        reach = np.empty(n_cam)
        for r0 in depths:
            if r0 <= 1.05 * c_norm.max():
                continue
            mask, seen, n_mask, only, blind, gap = 0, 0, 0, -1, True, -np.inf
            for j in range(n_cam):
                cen = math.asin(c_norm[j] / r0) if r0 < np.inf else 0.0   # p - c_j against p's direction
                reach[j] = _lens_lipschitz(theta_c[j] + eps + cen, K0[j], K1[j]) * l_hit[j] * (eps + cen)
                if blind and _sight_cap(c0 * far, c1 * far, c2 * far, eps + cen, j, C, A, M, K0, K1, axis, rot_norm,
                                        focal, lens_k1, principal, sensor, surely_angle, view_angle) != MISSES:
                    blind = False
                if theta_c[j] - eps - cen > view_angle[j] + CELL_SAFETY:
                    continue                       # j does not see the cell's points
                # j's image of any cell point lies within reach[j] of S_j: there a camera that surely sees its
                # sphere point outscores j (j's image is outside j's region)
                # (its margin there is then at most score_at[j, j] - score_at[j, m] + L[j, m] reach[j]: the
                # bound a gap's candidates must beat, the least over such m)
                bound = _outscored(j, score_at[j], reach[j], S[j, 0] / rho_far, S[j, 1] / rho_far, S[j, 2] / rho_far,
                                   L, gfar, C, A, M, K0, K1, axis, rot_norm, focal, lens_k1, principal, sensor,
                                   surely_angle, view_angle)
                if bound < np.inf:
                    gap = max(gap, bound)
                else:
                    mask |= 1 << j
                    n_mask += 1
                    only = j
                    if _sight_cap(c0 * far, c1 * far, c2 * far, eps + cen, j, C, A, M, K0, K1, axis, rot_norm, focal,
                                  lens_k1, principal, sensor, surely_angle, view_angle) == SEES:
                        seen |= 1 << j
            if blind and blind_r[cell] == np.inf:
                blind_r[cell] = r0
            if blind and sure_r[cell] == np.inf:
                # no camera sees the points: the nearest axis from the camera centres takes them; sure where one
                # axis is nearer than every other for every point of the cell (sure_cam -2 - k: not owned)
                k = np.argmin(theta_c)
                ok = True
                for j in range(n_cam):
                    cen_k = math.asin(c_norm[k] / r0) if r0 < np.inf else 0.0
                    cen_j = math.asin(c_norm[j] / r0) if r0 < np.inf else 0.0
                    if j != k and not theta_c[k] + eps + cen_k + CELL_SAFETY < theta_c[j] - eps - cen_j:
                        ok = False
                if ok:
                    sure_cam[cell], sure_r[cell] = -2 - k, r0
                    break
            for level in range(MAX_CANDIDATES):
                if n_mask <= MAX_CANDIDATES - level and cand_r[cell, level] == np.inf:
                    cand[cell, level], cand_seen[cell, level], cand_r[cell, level] = mask, seen, r0
                    cand_gap[cell, level] = gap
            if n_mask == 1 and (seen >> only) & 1:
                # the one candidate owns the points: its image lies in its region (it outscores every other
                # camera within reach of S_k, and surely sees the sphere points there)
                k = only
                leads = True
                for m in range(n_cam):
                    if m != k and not score_at[k, k] - score_at[k, m] > L[k, m] * reach[k] + CELL_SAFETY:
                        leads = False
                if leads and \
                        _sight_cap(S[k, 0] / rho_far, S[k, 1] / rho_far, S[k, 2] / rho_far, reach[k] * gfar[k], k, C,
                                   A, M, K0, K1, axis, rot_norm, focal, lens_k1, principal, sensor, surely_angle,
                                   view_angle) == SEES:
                    sure_cam[cell], sure_r[cell] = k, r0
                    break


def owner_cells(F, depths, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB, rot_norm, focal,
                lens_k1, principal, sensor, surely_cos, view_cos, W, H):
    """Per cube cell of directions (F x F per face), what the seam rule gives for the cell's points, proven
    from bounds (docs/kernels.md, "Owner cells"):

    - sure_cam, sure_r: the one camera that owns every head-frame point of the cell at a distance >= sure_r
      from the head centre (inf: none), seeing it surely; or -2 - k where no camera sees those points and
      camera k's axis is the nearest to every one (they go through k, owned by none);
    - cand, cand_r (n_cell, MAX_CANDIDATES): level l, a bit mask of at most MAX_CANDIDATES - l cameras
      outside which no camera owns a point of the cell at a distance >= cand_r[:, l];
    - cand_seen: of those, a mask of the cameras that surely see every such point;
    - cand_gap: a bound on the seam margin (_region_margin) of every camera outside the mask that sees such a
      point (-inf: none): a point the candidates leave in a gap goes to the candidate of the largest margin
      where that margin exceeds it;
    - blind_r: from this distance on no camera sees a point of the cell (the nearest axis takes it).

    depths (ascending): the distances tried for sure_r and cand_r."""
    n_cell = 6 * F * F
    sure_cam = np.full(n_cell, -1, np.int8)
    sure_r = np.full(n_cell, np.inf, np.float32)
    cand = np.zeros((n_cell, MAX_CANDIDATES), np.int64)
    cand_seen = np.zeros((n_cell, MAX_CANDIDATES), np.int64)
    cand_r = np.full((n_cell, MAX_CANDIDATES), np.inf, np.float32)
    cand_gap = np.full((n_cell, MAX_CANDIDATES), np.inf)
    blind_r = np.full(n_cell, np.inf, np.float32)
    run_blocks(_owner_cells_blocks, n_cell, 1, F, depths, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B,
               rho_B_axis, rho2_BB, rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H, sure_cam,
               sure_r, cand, cand_seen, cand_r, cand_gap, blind_r)
    return sure_cam, sure_r, cand, cand_seen, cand_r, cand_gap, blind_r


@kernel(nogil=True)
def _direction_cells_blocks(b0, b1, F, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, rot_norm, focal,
                            lens_k1, principal, sensor, surely_cos, view_cos, owner):
    """direction_cells's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n_cell, n_cam = 6 * F * F, C.shape[0]
    _, _, gfar, surely_angle, view_angle, L = _proof_bounds(C, axis, rho_B, rho_far, surely_cos, view_cos)
    for cell in range(b0, b1):
        c0, c1, c2, eps = _cell_cap(cell, F)
        sc = np.empty(n_cam)
        _scores(c0, c1, c2, axis, rho_B, rho_B_axis, rho2_BB, sc)
        k = np.argmax(sc)
        leads = True
        for j in range(n_cam):
            if j != k and not sc[k] - sc[j] > L[k, j] * eps + CELL_SAFETY:
                leads = False
        if not leads:
            continue
        X0, X1, X2 = c0 / rho_far, c1 / rho_far, c2 / rho_far
        sight = _sight_cap(X0, X1, X2, eps * gfar[k], k, C, A, M, K0, K1, axis, rot_norm, focal, lens_k1, principal,
                           sensor, surely_angle, view_angle)
        if sight == SEES:
            owner[cell] = k
        elif sight == MISSES:             # the nearest axis of all, if no camera sees any sphere point here
            for j in range(n_cam):
                if j != k and _sight_cap(X0, X1, X2, eps * gfar[j], j, C, A, M, K0, K1, axis, rot_norm, focal,
                                         lens_k1, principal, sensor, surely_angle, view_angle) != MISSES:
                    break
            else:
                owner[cell] = k


def direction_cells(F, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB, rot_norm, focal, lens_k1,
                    principal, sensor, surely_cos, view_cos):
    """Per cube cell of stitched directions (F x F per face): the camera whose region holds every direction
    of the cell (-1: not one), proven from bounds: it is the nearest axis by more than the cell can move the
    scores, and surely sees every sphere point of the cell, or no camera sees any (docs/kernels.md, "Owner
    cells")."""
    n_cell = 6 * F * F
    owner = np.full(n_cell, -1, np.int8)
    run_blocks(_direction_cells_blocks, n_cell, 1, F, C, A, M, K0, K1, axis, rho_far, rho_B, rho_B_axis, rho2_BB,
               rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, owner)
    return owner


@kernel(nogil=True)
def _cap_owners_blocks(b0, b1, caps, depth, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB,
                       rot_norm, focal, lens_k1, principal, sensor, surely_cos, view_cos, W, H, owner):
    """cap_owners's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    n_cam = C.shape[0]
    _, l_hit, gfar, surely_angle, view_angle, L = _proof_bounds(C, axis, rho_B, rho_far, surely_cos, view_cos)
    sc = np.empty(n_cam)
    rad, theta, sight = np.empty(n_cam), np.empty(n_cam), np.empty(n_cam, np.int64)
    for i in range(b0, b1):
        x0, x1, x2, eps = depth * caps[i, 0], depth * caps[i, 1], depth * caps[i, 2], caps[i, 3]
        owner[i] = -1
        near = True
        for j in range(n_cam):
            # the cap's points p (|p - x| <= depth eps) seen from camera j's centre: within rad of x's direction
            a0, a1, a2 = x0 - C[j, 0], x1 - C[j, 1], x2 - C[j, 2]
            dist = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            if not depth * eps < dist:
                near = False
                break
            rad[j] = math.asin(depth * eps / dist) + CELL_SAFETY
            theta[j] = _angle(a0, a1, a2, axis[j, 0], axis[j, 1], axis[j, 2])
            sight[j] = UNKNOWN
        if not near:
            continue
        k, owns_seen = -1, False
        for j in range(n_cam):
            sight[j] = _sight_cap(x0, x1, x2, rad[j], j, C, A, M, K0, K1, axis, rot_norm, focal, lens_k1, principal,
                                  sensor, surely_angle, view_angle)
            if sight[j] == MISSES:
                continue
            # j owns none of the points where a camera that surely sees the sphere points within reach of S_j
            # outscores j there by more than the margin can move; else j is the first that may own one
            reach = _lens_lipschitz(theta[j] + rad[j], K0[j], K1[j]) * l_hit[j] * rad[j]
            s0, s1, s2, _, _ = _through(x0, x1, x2, j, C, A, EA, K0, K1, B, rho, W, H)
            _scores(s0, s1, s2, axis, rho_B, rho_B_axis, rho2_BB, sc)
            X0, X1, X2 = s0 / rho_far, s1 / rho_far, s2 / rho_far
            if _outscored(j, sc, reach, X0, X1, X2, L, gfar, C, A, M, K0, K1, axis, rot_norm, focal, lens_k1,
                          principal, sensor, surely_angle, view_angle) < np.inf:
                continue
            leads = True
            for m in range(n_cam):
                if m != j and not sc[j] - sc[m] > L[j, m] * reach + CELL_SAFETY:
                    leads = False
            # j's image of every point it sees lies in its region: j outscores every other camera there, and
            # either surely sees those sphere points or no other camera sees any of them
            k = j
            if leads:
                owns_seen = _sight_cap(X0, X1, X2, reach * gfar[j], j, C, A, M, K0, K1, axis, rot_norm, focal,
                                       lens_k1, principal, sensor, surely_angle, view_angle) == SEES
                for m in range(n_cam):
                    if not owns_seen and m != j and _sight_cap(X0, X1, X2, reach * gfar[m], m, C, A, M, K0, K1, axis,
                                                               rot_norm, focal, lens_k1, principal, sensor,
                                                               surely_angle, view_angle) != MISSES:
                        break
                else:
                    owns_seen = True
            break
        if k >= 0 and not owns_seen:
            continue
        if k >= 0 and sight[k] == SEES:
            owner[i] = k            # k owns every point
            continue
        # the points k (if any) does not see go through the camera whose axis is the nearest from the centres
        # where no camera sees them: k's, for every point, and no other camera sees any
        nearest = np.argmin(theta)
        for j in range(n_cam):
            if j != nearest and not theta[nearest] + rad[nearest] < theta[j] - rad[j]:
                nearest = -1
                break
        if nearest < 0 or (k >= 0 and nearest != k) or (k < 0 and sight[nearest] != MISSES):
            continue
        for j in range(n_cam):
            if j != nearest and sight[j] == UNKNOWN:
                sight[j] = _sight_cap(x0, x1, x2, rad[j], j, C, A, M, K0, K1, axis, rot_norm, focal, lens_k1,
                                      principal, sensor, surely_angle, view_angle)
            if j != nearest and sight[j] != MISSES:
                break
        else:
            owner[i] = nearest


CAPS_PER_THREAD = 64     # a cap's proof takes about a microsecond: a second thread pays from a few dozen


def cap_owners(caps, depth, C, A, EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB, rot_norm, focal,
               lens_k1, principal, sensor, surely_cos, view_cos, W, H):
    """(N,) int64: per cap of directions (N, 4: unit centre, angular radius), the camera through which the
    seam rule sends every head-frame point at distance ``depth`` in those directions, proven from bounds as
    the owner cells' sure tier (docs/kernels.md, "Maps"), or -1. The first camera in the layout's order that
    may own such a point must own them all (a camera after it may own some too: the first owner wins)."""
    owner = np.empty(len(caps), np.int64)
    run_blocks(_cap_owners_blocks, len(caps), 1, np.ascontiguousarray(caps, dtype=np.float64), float(depth), C, A,
               EA, M, K0, K1, B, axis, rho, rho_far, rho_B, rho_B_axis, rho2_BB, rot_norm, focal, lens_k1, principal,
               sensor, surely_cos, view_cos, W, H, owner, min_items=CAPS_PER_THREAD)
    return owner


@kernel(nogil=True)
def _sure_cap_blocks(b0, b1, caps, depth, F, sure_cam, sure_r, owner):
    """sure_cap_cameras's work on its blocks b0 .. b1 - 1 (one thread's run: threads.run_blocks)."""
    for i in range(b0, b1):
        c0, c1, c2, eps = caps[i, 0], caps[i, 1], caps[i, 2], caps[i, 3]
        owner[i] = -1
        a0, a1, a2 = abs(c0), abs(c1), abs(c2)
        # the face of the middle's largest component (_cube_cell's numbering), its gnomonic coordinates
        if a0 >= a1 and a0 >= a2:
            face, m, s, t, rest = (0 if c0 > 0 else 1), a0, c1, c2, max(a1, a2)
        elif a1 >= a2:
            face, m, s, t, rest = (2 if c1 > 0 else 3), a1, c0, c2, max(a0, a2)
        else:
            face, m, s, t, rest = (4 if c2 > 0 else 5), a2, c0, c1, max(a0, a1)
        # every direction d of the cap (|d - c| <= eps) has the same largest component (else: not decided
        # here), and its coordinates d_s / |d_m| within eps sqrt(c_m^2 + c_s^2) / (|c_m| (|c_m| - eps))
        # of the middle's (|d_s c_m - c_s d_m| <= |d - c| |(c_m, c_s)|)
        if not m - eps > rest + eps:
            continue
        ds = eps * math.sqrt(m * m + s * s) / (m * (m - eps))
        dt = eps * math.sqrt(m * m + t * t) / (m * (m - eps))
        i0 = min(max(int((s / m - ds + 1.0) * 0.5 * F), 0), F - 1)
        i1 = min(max(int((s / m + ds + 1.0) * 0.5 * F), 0), F - 1)
        j0 = min(max(int((t / m - dt + 1.0) * 0.5 * F), 0), F - 1)
        j1 = min(max(int((t / m + dt + 1.0) * 0.5 * F), 0), F - 1)
        cam = -1
        for ci in range(i0, i1 + 1):
            for cj in range(j0, j1 + 1):
                cell = (face * F + ci) * F + cj
                k = sure_cam[cell] if depth >= sure_r[cell] else -1
                if k <= -2:                 # seen by no camera, taken by one
                    k = -2 - k
                if k < 0 or (cam >= 0 and k != cam):
                    cam = -2
                    break
                cam = k
            if cam == -2:
                break
        owner[i] = max(cam, -1)


def sure_cap_cameras(caps, depth, F, sure_cam, sure_r):
    """(N,) int64: per cap of directions (N, 4: unit centre, angular radius), the camera the owner cells'
    sure tier (``owner_cells``) gives every cube cell the cap overlaps at distance ``depth`` (the owner, or
    the camera that takes points none sees), or -1 where they are not one camera or the cap crosses a
    cube face's edge."""
    owner = np.empty(len(caps), np.int64)
    run_blocks(_sure_cap_blocks, len(caps), 1, np.ascontiguousarray(caps, dtype=np.float64), float(depth), int(F),
               sure_cam, sure_r, owner)
    return owner
