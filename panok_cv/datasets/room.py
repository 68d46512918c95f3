"""The simulated 360-degree calibration room (the package's bundled data; issue 'demo').

Room frame: X east, Y north, Z up, metres, origin on the floor. The room is 8.0 x 6.4 x 3.0 m. Control
points sit in 11 depth layers, as in the paper's room: four walls, the ceiling, the floor and five
posts at 1.2-2.8 m from the head; the ceiling targets lie within 1.8 m of the zenith, so that the top
camera sees its own. 92 control points (the paper's count); check points on the same
surfaces plus free-standing targets at other depths, never used in a fit. The head stands near the
room centre at 1.45 m with a random heading and a small tilt. Targets are not occluded by the posts.
"""
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..io import json_text, points_csv_text, atomic_write_text, read_points_csv, rounded
from .simulator import CameraErrors, simulated_head
from .factory_head import factory_head, Drift
from ..heads import factory_file

ROOM_MIN = np.array([-3.6, -3.0, 0.0])
ROOM_MAX = np.array([4.4, 3.4, 3.0])
HEAD_CENTRE = np.array([0.25, 0.15, 1.45])
# (name, kind, parameter): walls at a coordinate, posts at (distance from head m, azimuth deg)
LAYERS = (
    ("wall-north", "wall", (1, ROOM_MAX[1])), ("wall-south", "wall", (1, ROOM_MIN[1])),
    ("wall-east", "wall", (0, ROOM_MAX[0])), ("wall-west", "wall", (0, ROOM_MIN[0])),
    ("ceiling", "plane-z", ROOM_MAX[2]), ("floor", "plane-z", ROOM_MIN[2]),
    ("post-1.2m", "post", (1.2, 30.0)), ("post-1.6m", "post", (1.6, 130.0)), ("post-2.0m", "post", (2.0, 215.0)),
    ("post-2.4m", "post", (2.4, 290.0)), ("post-2.8m", "post", (2.8, 80.0)),
)
CONTROL_PER_LAYER = (12, 12, 11, 11, 10, 8, 6, 6, 6, 5, 5)  # 92
DEFAULT_SEED = 2024
BUNDLED = "ladybug2-room"


@dataclass
class PointSet:
    """ids (N,), p_world (N, 3) metres, q (N, 2) observed pixels, q_true (N, 2) noise-free, layer (N,)."""
    ids: list
    p_world: np.ndarray
    q: np.ndarray
    q_true: np.ndarray
    layer: np.ndarray


@dataclass
class Room:
    image_size: tuple
    control: PointSet
    check: PointSet
    rvec: np.ndarray
    tvec: np.ndarray
    noise_px: float
    seed: int
    head: object = None  # the SimulatedHead (None when read from files)
    meta: dict = field(default_factory=dict)


def _candidates(kind, param, n, rng, head_pos):
    if kind == "wall":
        axis, coord = param
        other = 1 - axis
        p = np.empty((n, 3))
        p[:, axis] = coord
        p[:, other] = rng.uniform(ROOM_MIN[other] + 0.3, ROOM_MAX[other] - 0.3, n)
        p[:, 2] = rng.uniform(0.3, 2.7, n)
        return p
    if kind == "plane-z":
        if param == ROOM_MAX[2]:
            # ceiling targets around the zenith, where the top camera sees them (it needs its own points)
            r, a = 1.8 * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
            return np.column_stack([head_pos[0] + r * np.cos(a), head_pos[1] + r * np.sin(a), np.full(n, param)])
        return np.column_stack([rng.uniform(ROOM_MIN[0] + 0.3, ROOM_MAX[0] - 0.3, n),
                                rng.uniform(ROOM_MIN[1] + 0.3, ROOM_MAX[1] - 0.3, n), np.full(n, param)])
    if kind == "post":
        dist, az = param
        a = np.deg2rad(az)
        toward = -np.array([np.sin(a), np.cos(a), 0.0])
        centre = head_pos + dist * np.array([np.sin(a), np.cos(a), 0.0])
        side = np.array([-toward[1], toward[0], 0.0])
        face = centre + 0.075 * toward
        return face + rng.uniform(-0.06, 0.06, (n, 1)) * side + \
            np.column_stack([np.zeros(n), np.zeros(n), rng.uniform(0.3, 2.6, n) - face[2]])
    raise ValueError(kind)


def _tripod_candidates(n, rng, head_pos):
    d = rng.uniform(1.0, 4.5, n)
    a = rng.uniform(0, 2 * np.pi, n)
    p = head_pos + np.column_stack([d * np.sin(a), d * np.cos(a), np.zeros(n)])
    p[:, 2] = rng.uniform(0.4, 2.6, n)
    inside = np.all((p > ROOM_MIN + 0.2) & (p < ROOM_MAX - 0.2), axis=1)
    return p[inside]


def head_pose(rng, position_sigma=0.05, tilt_deg=1.5):
    """rvec, tvec (world -> head) of a head near the room centre, random heading, small tilt."""
    yaw = rng.uniform(0, 2 * np.pi)
    z_h = np.array([np.sin(yaw), np.cos(yaw), 0.0])
    y_h = np.array([0.0, 0.0, -1.0])
    R_base = np.vstack([np.cross(y_h, z_h), y_h, z_h])
    tilt = Rotation.from_rotvec(np.deg2rad(tilt_deg) * np.append(rng.normal(size=2), 0.0)).as_matrix()
    R = tilt @ R_base
    centre = HEAD_CENTRE + position_sigma * rng.normal(size=3)
    return Rotation.from_matrix(R).as_rotvec(), -R @ centre, centre


def _visible(head, R, t, p_world):
    q = head.pano_from_head(p_world @ R.T + t)
    return q, np.all(np.isfinite(q), axis=1)


FACTORY_HEADS = {"ladybug5p-factory": "ladybug5p"}   # a real factory file shipped with panok_cv


def _is_factory(head):
    return isinstance(head, str) and (head in FACTORY_HEADS or head.endswith((".conf", ".cal")))


def simulate_room(seed=DEFAULT_SEED, head="ladybug2", n_check=400, noise_px=0.3, stitch_radius_m=None,
                  offset_m=None, errors=CameraErrors(), image_size=(2048, 1024), control_per_layer=None,
                  drift=None, seam_origin="head"):
    """Simulate one panorama of the room: control and check points with observed pixels.

    head: 'ladybug2', 'ladybug5p' or a layout .json path (the nominal head the stitcher assumes, the truth
    that head with random ``errors``), or a REAL factory calibration ('ladybug5p-factory', or a
    ladybug.conf / .cal path: its real lenses and domains, the truth drifted by ``drift``, a
    datasets.Drift; seams seen from ``seam_origin``, 'head' or 'camera'). offset_m: ring radius of the
    camera centres (default: the layout's; not for factory heads); stitch_radius_m: the stitcher's
    sphere (default: the layout's or file's, 20 m); noise_px: measurement noise sigma per axis.
    """
    rng = np.random.default_rng(seed)
    if _is_factory(head):
        path = factory_file(FACTORY_HEADS[head]) if head in FACTORY_HEADS else head
        sim = factory_head(rng, path, drift or Drift(), image_size, stitch_radius_m, seam_origin)
    else:
        sim = simulated_head(rng, head, stitch_radius_m, offset_m, errors, image_size)
    rvec, tvec, centre = head_pose(rng)
    R = Rotation.from_rotvec(rvec).as_matrix()
    counts = CONTROL_PER_LAYER if control_per_layer is None else control_per_layer

    def draw(layer_idx, n):
        name, kind, param = LAYERS[layer_idx]
        got_p, got_q = [], []
        while sum(len(x) for x in got_p) < n:
            cand = _candidates(kind, param, 4 * n + 8, rng, centre)
            q, ok = _visible(sim, R, tvec, cand)
            got_p.append(cand[ok])
            got_q.append(q[ok])
        return np.vstack(got_p)[:n], np.vstack(got_q)[:n]

    def draw_layers(per_layer):
        ps, qs, layers = [], [], []
        for i, n in enumerate(per_layer):
            p, q = draw(i, n)
            ps.append(p)
            qs.append(q)
            layers += [i] * n
        return ps, qs, layers

    ctrl_p, ctrl_q, ctrl_layer = draw_layers(counts)
    n_surface = int(round(0.7 * n_check))
    per = np.maximum(1, np.round(np.asarray(counts) / sum(counts) * n_surface)).astype(int)
    chk_p, chk_q, chk_layer = draw_layers(per)
    n_tripod = n_check - sum(per)
    got = 0
    while got < n_tripod:
        cand = _tripod_candidates(4 * n_tripod, rng, centre)
        q, ok = _visible(sim, R, tvec, cand)
        take = min(n_tripod - got, int(ok.sum()))
        chk_p.append(cand[ok][:take])
        chk_q.append(q[ok][:take])
        chk_layer += [len(LAYERS)] * take
        got += take

    def point_set(prefix, ps, qs, layers):
        p = np.vstack(ps)
        q_true = np.vstack(qs)
        q = q_true + noise_px * rng.normal(size=q_true.shape)
        q[:, 0] = np.mod(q[:, 0] + 0.5, image_size[0]) - 0.5
        return PointSet([f"{prefix}{k + 1:03d}" for k in range(len(p))], p, q, q_true, np.array(layers))

    control = point_set("C", ctrl_p, ctrl_q, ctrl_layer)
    check = point_set("K", chk_p, chk_q, chk_layer)
    meta = {"generator": "panok_cv.datasets.simulate_room", "seed": seed, "head": sim.nominal.name,
            "noise_px": noise_px, "stitch_radius_m": sim.stitch_radius_m, "image_size": list(image_size),
            "layers": [l[0] for l in LAYERS] + ["tripod (check points only)"],
            "truth": {"rvec": rvec.tolist(), "tvec": tvec.tolist(), "head_centre_world": centre.tolist(),
                      "cameras": [_camera_truth(c) for c in sim.true_cameras]}}
    return Room(tuple(image_size), control, check, rvec, tvec, noise_px, seed, sim, meta)


# Room files are written at a stated precision (1e-6 m, 1e-6 px; room.json 1e-9), never in full float repr:
# the last digits of a simulated value differ between processors, the stated ones do not.
FILE_DECIMALS = 6
META_DECIMALS = 9


def _camera_truth(c):
    out = {"centre": np.asarray(c.centre).tolist(), "head_from_camera": np.asarray(c.head_from_camera).tolist()}
    for key in ("name", "focal_px", "k1", "lens_scale"):
        if hasattr(c, key):
            out[key] = getattr(c, key)
    if hasattr(c, "principal_point"):
        out["principal_point"] = list(c.principal_point)
    return out


def room_files_text(room):
    """{file name: text} of a room: control.csv (id,X,Y,Z,u,v,layer), check.csv (+ u_true, v_true), room.json,
    coordinates and pixels to FILE_DECIMALS decimals."""
    c, k = room.control, room.check
    note = (f"panok_cv simulated Ladybug calibration room, seed {room.seed}, image {room.image_size[0]}x"
            f"{room.image_size[1]}, noise {room.noise_px} px per axis; room frame metres, pixels with (0,0) at "
            f"the centre of the top-left pixel")
    d = FILE_DECIMALS
    ctrl = points_csv_text(["id", "X", "Y", "Z", "u", "v", "layer"], c.ids,
                           np.column_stack([c.p_world, c.q, c.layer]), note, decimals=[d] * 5 + [0])
    chk = points_csv_text(["id", "X", "Y", "Z", "u", "v", "u_true", "v_true", "layer"], k.ids,
                          np.column_stack([k.p_world, k.q, k.q_true, k.layer]), note + "; never used for fitting",
                          decimals=[d] * 7 + [0])
    return {"control.csv": ctrl, "check.csv": chk, "room.json": json_text(rounded(room.meta, META_DECIMALS))}


def write_room(room, folder):
    """Write the room's CSV files and room.json into ``folder`` (created if needed), atomically each."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in room_files_text(room).items():
        atomic_write_text(folder / name, text)
    return folder


def read_room(folder):
    """A :class:`Room` from files written by :func:`write_room` (head is None)."""
    import json
    folder = Path(folder)
    meta = json.loads((folder / "room.json").read_text(encoding="utf-8"))
    c = read_points_csv(folder / "control.csv", ("X", "Y", "Z", "u", "v"), optional=("layer",))
    k = read_points_csv(folder / "check.csv", ("X", "Y", "Z", "u", "v"), optional=("u_true", "v_true", "layer"))

    def ps(t, truth):
        q = t.array("u", "v")
        return PointSet(t.ids, t.array("X", "Y", "Z"), q, t.array("u_true", "v_true") if truth else q,
                        t.columns.get("layer", np.zeros(len(t))).astype(int))

    return Room(tuple(meta["image_size"]), ps(c, False), ps(k, True), np.array(meta["truth"]["rvec"]),
                np.array(meta["truth"]["tvec"]), meta["noise_px"], meta["seed"], None, meta)


def ladybug2_room(seed=None, **kwargs):
    """The bundled Ladybug2 room. seed=None reads the files shipped in the package (made with
    seed 2024); any other seed (or keyword) simulates a new room with :func:`simulate_room`."""
    if seed is None and not kwargs:
        ref = resources.files("panok_cv").joinpath("datasets/data").joinpath(BUNDLED)
        with resources.as_file(ref) as folder:
            return read_room(folder)
    return simulate_room(DEFAULT_SEED if seed is None else seed, **kwargs)
