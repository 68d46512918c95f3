"""Panorama poses: panoramas.csv (docs/formats.md) and trajectory errors against a ground truth.

A pose is head_from_world: x_head = R x_world + t, as COLMAP's images.txt writes cam_from_world
(QW QX QY QZ TX TY TZ). The head centre in the world is -R^T t.
"""
import csv
import io

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .errors import FileFormatError
from .io import atomic_write_text, format_float, _read_text

COLUMNS = ("name", "registered", "qw", "qx", "qy", "qz", "tx", "ty", "tz")
DECIMALS = 9


def poses_csv_text(names, poses):
    """panoramas.csv text: one row per name; poses[i] is (R (3, 3), t (3,)) or None (not registered)."""
    lines = [",".join(COLUMNS)]
    for name, pose in zip(names, poses):
        if pose is None:
            lines.append(f"{name},0" + "," * 7)
            continue
        R, t = pose
        x, y, z, w = Rotation.from_matrix(np.asarray(R, float)).as_quat()
        values = [w, x, y, z, *np.asarray(t, float).ravel()]
        lines.append(f"{name},1," + ",".join(format_float(v, DECIMALS) for v in values))
    return "\n".join(lines) + "\n"


def write_poses_csv(path, names, poses):
    atomic_write_text(path, poses_csv_text(names, poses))


def read_poses_csv(path):
    """(names, poses) from a panoramas.csv: poses[i] (R, t) or None for an unregistered panorama."""
    text = _read_text(path)
    rows = [r for r in csv.reader(io.StringIO(text)) if r and not r[0].lstrip().startswith("#")]
    if not rows or [h.strip().lower() for h in rows[0]] != list(COLUMNS):
        raise FileFormatError(f"{path}: expected the header {','.join(COLUMNS)}")
    names, poses = [], []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(COLUMNS):
            raise FileFormatError(f"{path}: row {line}: {len(row)} fields, expected {len(COLUMNS)}")
        names.append(row[0].strip())
        if row[1].strip() == "0":
            poses.append(None)
            continue
        try:
            v = np.array([float(x) for x in row[2:]])
        except ValueError:
            raise FileFormatError(f"{path}: row {line}: a pose field is not a number") from None
        q = v[:4]
        if not np.all(np.isfinite(v)) or abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise FileFormatError(f"{path}: row {line}: the quaternion is not a finite unit quaternion")
        poses.append((Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix(), v[4:]))
    return names, poses


def centre_of(pose):
    R, t = pose
    return -np.asarray(R).T @ np.asarray(t)


def align_sim3(src, dst):
    """(s, R, t) minimising |dst - (s R src + t)|^2 over points (N, 3), N >= 3 (Umeyama)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (a * a).sum(axis=1).mean()
    return s, R, md - s * R @ ms


def trajectory_errors(estimated, truth, iterations=50):
    """Errors of estimated poses against the truth (lists of head_from_world (R, t), None where not
    registered), after the Sim(3) (s, W, t) that best maps the estimated head centres onto the true ones:
    - ``centre_rms_m``: head-centre RMS (the truth's unit), ``scale``: s (1.0: the estimate is metric);
    - ``rotation_rms_deg``: RMS over all pairs of registered panoramas of the angle between the estimated
      and the true relative rotation R_i^T R_j (in the world frame, the estimate's turned by the world
      rotation W that fits these relative rotations best, starting from the Sim(3)'s: so the head
      centres' errors do not enter). It does not depend on how the head frame is turned in the head
      (R_i -> G R_i), which one calibration room cannot fix better than its cameras' mean rotation
      error (docs/sfm.md);
    - ``lever_arm_m`` and ``centre_rms_lever_m``: the same for the head frame's origin, which a room fixes
      only as well as its cameras' mean centre error: the estimated head origin's offset p in the true
      head frame, fitted with the Sim(3), and the centre RMS left once it is removed."""
    both = [i for i, (e, t) in enumerate(zip(estimated, truth)) if e is not None and t is not None]
    out = {"registered": sum(e is not None for e in estimated), "panoramas": len(truth)}
    keys = ("centre_rms_m", "scale", "rotation_rms_deg", "lever_arm_m", "centre_rms_lever_m")
    if len(both) < 3:
        return {**out, **{k: None for k in keys}}
    ce = np.array([centre_of(estimated[i]) for i in both])
    ct = np.array([centre_of(truth[i]) for i in both])
    Re = np.array([estimated[i][0] for i in both])
    Rt = np.array([truth[i][0] for i in both])
    s, W, t = align_sim3(ce, ct)
    res = ct - (s * ce @ W.T + t)
    pairs = [(a, b) for a in range(len(both)) for b in range(a + 1, len(both))]
    rel_e = np.array([Re[a].T @ Re[b] for a, b in pairs])
    rel_t = np.array([Rt[a].T @ Rt[b] for a, b in pairs])

    def pair_angles(w):
        Wr = Rotation.from_rotvec(w).as_matrix() @ W
        return Rotation.from_matrix(Wr @ rel_e @ Wr.T @ rel_t.transpose(0, 2, 1)).as_rotvec().ravel()

    angles = np.linalg.norm(pair_angles(least_squares(pair_angles, np.zeros(3)).x).reshape(-1, 3), axis=1)
    p = np.zeros(3)
    for _ in range(iterations):
        sp, Wp, tp = align_sim3(ce, ct + np.einsum("nji,j->ni", Rt, p))
        p = np.einsum("nij,nj->i", Rt, sp * ce @ Wp.T + tp - ct) / len(both)
    res_p = ct + np.einsum("nji,j->ni", Rt, p) - (sp * ce @ Wp.T + tp)
    return {**out, "centre_rms_m": float(np.sqrt((res ** 2).sum(axis=1).mean())), "scale": float(s),
            "rotation_rms_deg": float(np.rad2deg(np.sqrt(np.mean(np.square(angles))))),
            "lever_arm_m": float(np.linalg.norm(p)), "centre_rms_lever_m": float(np.sqrt((res_p ** 2).sum(axis=1).mean()))}
