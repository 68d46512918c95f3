"""The renderer's per-ray work, compiled (numba, cached): the first surface a ray meets in the scene
(the room's inside, then axis-aligned boxes) and its texture there, bilinear. Part of the simulator:
shares no code with the models."""
import math

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _bilinear(atlas, offset, w, h, x, y):
    x = min(max(x, 0.0), w - 1.001)
    y = min(max(y, 0.0), h - 1.001)
    i, j = int(x), int(y)
    fx, fy = x - i, y - j
    k = offset + j * w + i
    return ((1.0 - fx) * ((1.0 - fy) * atlas[k] + fy * atlas[k + w]) +
            fx * ((1.0 - fy) * atlas[k + 1] + fy * atlas[k + w + 1]))


@njit(cache=True, parallel=True)
def shade(o_head, d_head, R, centre, room_lo, room_hi, box_lo, box_hi, face_lo, tex_offset, tex_size, texel,
          atlas, out, t_out, face_out):
    """out[n] += grey value where the head-frame ray n (o_head, d_head; float32) meets the scene, for a
    head at head_from_world R and world centre ``centre``; t_out[n], face_out[n]: where (when not empty). Faces: room 0-5, then 6 per box, each
    numbered 2 * axis + (1 on the high side); a face's texture spans its two other axes from face_lo."""
    n_box = box_lo.shape[0]
    for n in prange(o_head.shape[0]):
        o = np.empty(3)
        d = np.empty(3)
        for a in range(3):   # world = R^T head + centre
            o[a] = centre[a] + R[0, a] * o_head[n, 0] + R[1, a] * o_head[n, 1] + R[2, a] * o_head[n, 2]
            d[a] = R[0, a] * d_head[n, 0] + R[1, a] * d_head[n, 1] + R[2, a] * d_head[n, 2]
        t_best, face = math.inf, -1
        for a in range(3):
            if d[a] != 0.0:
                bound = room_hi[a] if d[a] > 0 else room_lo[a]
                t = (bound - o[a]) / d[a]
                if t < t_best:
                    t_best, face = t, 2 * a + (1 if d[a] > 0 else 0)
        for b in range(n_box):
            t_near, t_far, a_near = -math.inf, math.inf, 0
            for a in range(3):
                if d[a] == 0.0:
                    if o[a] < box_lo[b, a] or o[a] > box_hi[b, a]:
                        t_near = math.inf
                    continue
                t1 = (box_lo[b, a] - o[a]) / d[a]
                t2 = (box_hi[b, a] - o[a]) / d[a]
                lo, hi = min(t1, t2), max(t1, t2)
                if lo > t_near:
                    t_near, a_near = lo, a
                t_far = min(t_far, hi)
            if t_near <= t_far and 1e-6 < t_near < t_best:
                t_best = t_near
                face = 6 + 6 * b + 2 * a_near + (1 if d[a_near] > 0 else 0)
        axis = (face % 6) // 2
        a1, a2 = (1, 2) if axis == 0 else ((0, 2) if axis == 1 else (0, 1))
        x = (o[a1] + t_best * d[a1] - face_lo[face, 0]) / texel
        y = (o[a2] + t_best * d[a2] - face_lo[face, 1]) / texel
        out[n] += _bilinear(atlas, tex_offset[face], tex_size[face, 0], tex_size[face, 1], x, y)
        if t_out.shape[0]:
            t_out[n] = t_best
            face_out[n] = face
