"""The non-central rig model (issue: reach the measurement noise on held-out points)."""
import warnings

import numpy as np
import pytest

import panok_cv as pk
from panok_cv.datasets import simulate_room
from panok_cv.kernels import rig as rig_kernel
from panok_cv.maps import MAP_TOLERANCE_PX
from panok_cv.models.ladybug_rig import LadybugRigModel, NO_CELLS
from panok_cv.rig_accuracy import ROOMS, rig_accuracy_table


def _heldout(model, room):
    e = pk.geometry.wrapped_pixel_error(model.project_world(room.check.p_world), room.check.q_true, 2048)
    return float(np.sqrt(np.mean(e ** 2)))


def test_noise_free_bundled_simulator_reproduced():
    room = simulate_room(pk.datasets.DEFAULT_SEED, noise_px=0.0)
    fit = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size, noise_px=0.0)
    assert fit.rms_px < 0.05
    assert _heldout(fit.model, room) < 0.05


def test_noisy_rooms_reach_the_noise():
    rows = rig_accuracy_table(rooms=[r for r in ROOMS if r[0] in (11, 12, 14)])
    for r in rows:
        # within 1.7 x the noise (0.3 px per axis), and far below the central model
        assert r["rig_heldout_px"] <= 1.7 * 0.3, r
        assert r["rig_heldout_px"] < 0.3 * r["equirect_heldout_px"], r


def test_ladybug5p_room_converges_from_default_prior():
    room = simulate_room(21, head="ladybug5p")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, rep = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig")
    assert rep["train_rms_px"] < 0.6
    assert _heldout(m, room) < 0.5
    assert m.parameters["centre_scale"] == pytest.approx(0.061 / 0.042, rel=0.15)  # the head's real size


def test_one_depth_warns_and_holds_offsets():
    room = simulate_room(22, n_check=10)
    ph = pk.model_class("equirect")(room.image_size, room.rvec, room.tvec).head_from_world(room.control.p_world)
    R = pk.geometry.rotation.rotation_and_jacobian(room.rvec)[0]
    on_sphere = ph / np.linalg.norm(ph, axis=1, keepdims=True) * 3.0
    p_world = (on_sphere - room.tvec) @ R
    q = room.head.pano_from_head(on_sphere)
    ok = np.all(np.isfinite(q), axis=1)
    with pytest.warns(pk.PanokWarning, match="one depth"):
        fit = LadybugRigModel.fit(p_world[ok], q[ok], room.image_size)
    names = fit.model.intrinsic_names()
    nominal = fit.model.nominal_parameters()
    for n, v, v0 in zip(names, fit.model.intrinsics, nominal):
        if n.endswith((".x", ".y", ".z")) or n == "inv_stitch_radius":
            assert v == v0, n


def test_head_option_and_fix():
    room = simulate_room(23, n_check=20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig",
                            head="ladybug5p", fix=["inv_stitch_radius"])
    assert m.layout.name == "ladybug5p"
    assert m.parameters["inv_stitch_radius"] == pytest.approx(1 / 20.0)
    with pytest.raises(pk.InputError, match="no parameter of ladybug-rig matches 'nope'"):
        pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig", fix=["nope"])


def _without_cells(model, p_head, count_owners=False):
    """The kernel without owner cells: every point from its own bounds (kernels.rig._project_general)."""
    return rig_kernel.project_by_owner(np.ascontiguousarray(p_head, dtype=np.float64), np.eye(3), np.zeros(3),
                                       count_owners, *NO_CELLS, *model._kernel_constants())


def _every_camera(model, p):
    """Brute force: each point through every camera; which own their image, those images, and for a
    point none owns the camera the rule falls back to: of those that see it, the largest seam margin
    (every camera's visibility of the sphere point computed), else the nearest axis."""
    n_cam = len(model.frames)
    cos = model._axis_cosines(p)
    owns = np.zeros((len(p), n_cam), bool)
    q = np.zeros((len(p), n_cam, 2))
    margin = np.full((len(p), n_cam), -np.inf)
    rho = float(model.intrinsics[-1])
    for i in range(n_cam):
        q[:, i], S = model._through_camera(p, i)
        raw = model.raw_from_head(p, i)
        w, h = model.layout.cameras[i].sensor_size
        on_sensor = (raw[:, 0] >= -0.5) & (raw[:, 0] <= w - 0.5) & (raw[:, 1] >= -0.5) & (raw[:, 1] <= h - 0.5)
        sees = (cos[:, i] > np.cos(np.deg2rad(110.0))) & on_sensor
        owns[:, i] = (model.owner(S) == i) & sees
        score = model._seam_scores(S, unit=True)
        for j in range(n_cam):
            score[~model.sees(S / rho, j), j] = -3.0
        others = np.delete(score, i, axis=1).max(axis=1)
        margin[sees, i] = (score[:, i] - others)[sees]
    nearest = np.argmax(cos, axis=1)
    fallback = np.where(np.isfinite(margin).any(axis=1), np.argmax(margin, axis=1), nearest)
    return owns, q, fallback


@pytest.mark.parametrize("head", ["ladybug2", "ladybug5p"])
def test_seam_rule_is_first_owner_in_layout_order(head):
    """The projection tries only the cameras that can own a point (its owner cell's proof, or a bound on
    how far its image can move); the result must equal trying every camera, points from 0.33 m out."""
    room = simulate_room(31, head=head, offset_m=0.08, stitch_radius_m=5.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size).model
    rng = np.random.default_rng(3)
    d = rng.normal(size=(60000, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) / rng.uniform(0.0, 3.0, (len(d), 1))
    owns, q_all, nearest = _every_camera(m, p)
    expect = np.where(owns.any(axis=1), np.argmax(owns, axis=1), nearest)
    twice = owns.sum(axis=1) > 1
    assert twice.sum() > 10 and (~owns.any(axis=1)).sum() > 10   # both kinds of seam point occur
    # the owner cells (built for a call this large) and each point's own bounds give the same answer
    for chosen, q, consistent in (m._project_by_owner(p, count_owners=True), _without_cells(m, p, True)):
        assert np.array_equal(chosen, expect)
        assert np.array_equal(consistent, owns.sum(axis=1) == 1)
        np.testing.assert_allclose(q, q_all[np.arange(len(p)), expect], atol=1e-9)
    assert np.array_equal(m._project_by_owner(p)[0], expect)


def test_points_seen_twice_match_the_stitcher():
    """Where parallax puts a point in two cameras' regions, the panorama holds both copies; the model
    returns the first camera's in the layout's order, as the simulated stitcher does."""
    room = simulate_room(7, offset_m=0.08, stitch_radius_m=5.0, noise_px=0.0)
    m = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size, noise_px=0.0).model
    rng = np.random.default_rng(4)
    d = rng.normal(size=(300000, 3))
    p_true = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.7, 3.0, (len(d), 1))
    R = pk.geometry.rotation.rotation_and_jacobian(room.rvec)[0]
    p_head = m.head_from_world((p_true - np.ravel(room.tvec)) @ R)
    owns, q_all, _ = _every_camera(m, p_head)
    twice = np.flatnonzero(owns.sum(axis=1) == 2)
    truth = room.head.pano_from_head(p_true[twice])
    assert len(twice) > 20 and np.all(np.isfinite(truth))
    first = np.argmax(owns[twice], axis=1)
    second = owns.shape[1] - 1 - np.argmax(owns[twice][:, ::-1], axis=1)
    q_model = m.project_head(p_head[twice])
    np.testing.assert_allclose(q_model, q_all[twice, first], rtol=0, atol=1e-9)   # the same copy (to rounding)
    err = pk.geometry.wrapped_pixel_error(q_model, truth, 2048)
    other = pk.geometry.wrapped_pixel_error(q_all[twice, second], truth, 2048)
    # near seams and close (0.7-3 m) the model's own error is a few tenths of a pixel; the other copy is
    # pixels away (a raw pixel near a sensor edge can flip which copies exist: a few exceptions)
    assert np.median(err) < 0.5 and np.median(other) > 2.0
    assert np.mean(err < other) > 0.9
    assert not m.in_domain(p_head[twice]).any()


@pytest.mark.parametrize("head", ["ladybug2", "ladybug5p"])
def test_sensor_margin_is_positive_exactly_where_the_camera_sees(head):
    """The table reads whether a camera sees a point from a tabulated sensor margin: its sign must be
    sees' (on the sensor and within the view limit), and it must measure raw pixels (so that the
    table's 1-pixel band means what it says)."""
    room = simulate_room(31, head=head)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        m = LadybugRigModel.fit(room.control.p_world, room.control.q, room.image_size).model
    rng = np.random.default_rng(8)
    d = rng.normal(size=(120000, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 20.0, (len(d), 1))
    for i in range(len(m.frames)):
        margin, seen = m.sensor_margin(p, i), m.sees(p, i)
        assert np.array_equal(margin > 0, seen)
        assert 100 < seen.sum() < len(p) - 100
        # near the sensor's left edge (away from its corners) the margin is the distance to it
        raw = m.raw_from_head(p[seen], i)
        w, h = m.layout.cameras[i].sensor_size
        left = np.flatnonzero((raw[:, 0] + 0.5 < 5.0) & (np.abs(raw[:, 1] - h / 2) < h / 4))
        assert len(left) > 5
        np.testing.assert_allclose(margin[seen][left], raw[left, 0] + 0.5, atol=1e-9)


def drifted(m, rng):
    """The model m with its cameras turned, moved and bent well beyond a factory's (0.5 deg, 5 mm, 2 %)."""
    x = m.intrinsics.copy()
    per = x[:8 * len(m.layout.cameras)].reshape(-1, 8)
    per[:, 0:3] += rng.normal(0, np.deg2rad(0.5), per[:, 0:3].shape)
    per[:, 3:6] += rng.normal(0, 0.005, per[:, 3:6].shape)
    per[:, 6:8] += rng.normal(0, 0.02, per[:, 6:8].shape)
    return m.copy_with(intrinsics=x)


def eight_camera_layout(path):
    """Seven side cameras on a 5 cm ring and a top camera: more cameras than the table holds."""
    import json
    from panok_cv.heads import ladybug2, HeadLayout, CameraSpec, _side_camera_frame
    top = ladybug2().cameras[5]
    cams = [CameraSpec(f"cam{k}", R, 0.05 * R[:, 2], 462.0, (383.5, 511.5), (768, 1024))
            for k, R in enumerate(_side_camera_frame(np.deg2rad(360.0 / 7 * k)) for k in range(7))]
    cams.append(CameraSpec("cam7", top.head_from_camera, top.centre, top.focal_px, top.principal_point, top.sensor_size))
    path.write_text(json.dumps(HeadLayout("eight-camera test head", tuple(cams), 20.0, "test").to_dict()))
    return str(path)


def test_an_eight_camera_head_end_to_end(tmp_path):
    from panok_cv.geometry import pano
    from panok_cv.views import build_views
    head = eight_camera_layout(tmp_path / "eight.json")
    room = simulate_room(21, head=head)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", pk.PanokWarning)
        model, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model="ladybug-rig", head=head)
    assert len(model.layout.cameras) == 8
    own = model.camera_of_point(model.head_from_world(room.control.p_world))
    assert set(own) == set(range(8))                                   # every camera has its points
    err = pano.wrapped_pixel_error(model.project_world(room.check.p_world), room.check.q_true, room.image_size[0])
    assert np.sqrt(np.mean(err ** 2)) < 0.5
    # large batches (which build the owner cells) give the kernel's answer without them
    rng = np.random.default_rng(3)
    d = rng.normal(size=(60_000, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.0, 8.0, (60_000, 1))
    batch = model.projectPoints(p, jacobian=False)[0].reshape(-1, 2)
    plain = _without_cells(model, model.head_from_world(p))[1]
    ok = np.all(np.isfinite(plain), axis=1)
    assert ok.mean() > 0.9 and np.array_equal(np.isfinite(batch), np.isfinite(plain))
    assert np.max(pano.wrapped_pixel_error(batch[ok], plain[ok], room.image_size[0])) < 1e-9
    # a corrected panorama map against the exact projection of its pixels' rays
    K = np.array([[300.0, 0, 199.5], [0, 300.0, 149.5], [0, 0, 1]])
    mx, my = model.initUndistortRectifyMap(None, K, (400, 300), 5)
    x, y = np.meshgrid(np.arange(400.0), np.arange(300.0))
    rays = np.column_stack([(x.ravel() - 199.5) / 300, (y.ravel() - 149.5) / 300, np.ones(x.size)])
    want = model.project_head(model.default_depth() * rays / np.linalg.norm(rays, axis=1, keepdims=True))
    got = np.column_stack([mx.ravel(), my.ravel()])
    good = np.all(np.isfinite(want), axis=1) & (got[:, 0] >= 0)
    assert good.mean() > 0.95
    assert np.max(pano.wrapped_pixel_error(got[good], want[good], room.image_size[0])) <= MAP_TOLERANCE_PX
    _, views = build_views(model, "rig")                               # one virtual camera per camera
    assert [v.camera for v in views] == list(range(8))


@pytest.mark.parametrize("head", ["ladybug2", "ladybug5p", "eight"])
def test_beyond_a_cameras_view_limit_nothing_lands_on_its_sensor(head, tmp_path):
    """LadybugRigModel._sight_bounds' view limits, the seam rule's shortcut: past each camera's view limit (the nearer of
    VIEW_LIMIT and its sensor's farthest corner through its lens, widened by the rotation and lens
    mismatch) no point lands on its sensor, on heads turned and bent well beyond a factory's; and within
    15 deg inside the limit some point does (the limit is not the 110 deg of the view alone)."""
    from panok_cv.heads import load_head
    from panok_cv.models.ladybug_rig import VIEW_LIMIT
    layout = load_head(eight_camera_layout(tmp_path / "eight.json") if head == "eight" else head)
    rng = np.random.default_rng(11)
    m = drifted(LadybugRigModel((2048, 1024), layout=layout), rng)
    limit = np.arccos(m._sight_bounds()[1])
    k_const = m._camera_constants()
    assert np.all(limit <= VIEW_LIMIT) and np.any(limit < VIEW_LIMIT - np.deg2rad(10))
    for k, cam in enumerate(layout.cameras):
        axis, centre = k_const["axis"][k], k_const["C"][k]
        e1 = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        phi = rng.uniform(0, 2 * np.pi, 40000)
        for lo, hi, expect_on in ((limit[k], limit[k] + np.deg2rad(10), False), (limit[k] - np.deg2rad(15), limit[k], True)):
            theta = rng.uniform(lo, hi, len(phi))
            d = np.cos(theta)[:, None] * axis + np.sin(theta)[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
            raw = m.raw_from_head(centre + d * rng.uniform(0.5, 20.0, (len(d), 1)), k)
            w, h = cam.sensor_size
            on = (raw[:, 0] >= -0.5) & (raw[:, 0] <= w - 0.5) & (raw[:, 1] >= -0.5) & (raw[:, 1] <= h - 0.5)
            if expect_on:
                assert on.any() or limit[k] == VIEW_LIMIT, (head, k)
            else:
                assert not on.any(), (head, k, np.rad2deg(theta[on]).min())


@pytest.mark.parametrize("head", ["ladybug2", "ladybug5p", "eight"])
def test_compiled_full_jacobian_against_central_differences(head, tmp_path):
    """kernels.rig.jacobians and full_jacobian (which places each point's camera columns in the model's
    vector): every column (pose, each camera's rotation, centre and lens, the head scale, the inverse
    radius) against central differences of the projection, on heads whose cameras are
    turned, moved and bent well beyond a factory's (0.5 deg, 5 mm, 2 %), at 0.6 m to 40 m, sphere 4 m."""
    from panok_cv.geometry import pano
    from panok_cv.heads import load_head
    layout = load_head(eight_camera_layout(tmp_path / "eight.json") if head == "eight" else head)
    rng = np.random.default_rng(7)
    m = drifted(LadybugRigModel((2048, 1024), rvec=rng.normal(0, 0.2, 3), tvec=rng.normal(0, 0.3, 3), layout=layout),
                rng)
    x = m.intrinsics.copy()
    x[-1] = 1.0 / 4.0
    m = m.copy_with(intrinsics=x)
    d = rng.normal(size=(300, 3))
    p_head = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.6, 40.0, (300, 1))
    p = (p_head - m.tvec) @ cv2_rotation(m.rvec)                     # room points of those head points
    own = m.camera_of_point(p_head)
    m.fixed_owners = (p, own)                                          # differences through the same cameras
    _, J = m.project_world(p, jacobian=True)
    x0 = np.concatenate([m.rvec, m.tvec, m.intrinsics])
    for k in range(len(x0)):
        h = 1e-6 * max(1.0, abs(x0[k]))
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        mp, mm = m.copy_with(xp[:3], xp[3:6], xp[6:]), m.copy_with(xm[:3], xm[3:6], xm[6:])
        mp.fixed_owners = mm.fixed_owners = (p, own)
        diff = mp.project_world(p) - mm.project_world(p)
        diff[:, 0] = pano.wrap_du(diff[:, 0], 2048)
        num = diff / (2 * h)
        assert np.max(np.abs(J[:, :, k] - num) / np.maximum(1.0, np.abs(num))) < 1e-5, (head, k)


def cv2_rotation(rvec):
    import cv2
    return cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]


@pytest.mark.parametrize("head", ["ladybug2", "ladybug5p", "eight", "drifted"])
def test_map_cells_proven_one_camera_go_through_it_at_every_pixel(head, tmp_path):
    """The maps' proofs of one camera per cell (LadybugRigModel.one_camera_cells): the owner cells' sure
    tier under each cell's cap (kernels.rig.sure_cap_cameras) and the caps proven at the map's depth
    (kernels.rig.cap_owners), each on every cell: every map cell either gives a camera goes through that
    camera at every pixel, corners included (the seam rule point by point), for panoramas and a
    perspective view across the top seams, near (0.6 m) to far, on factory-like heads and one turned,
    moved and bent well beyond a factory's; and of the cells in one camera that the owner cells leave
    unproven (their coarse cells leave a band of 2-3 deg at each seam) the caps prove a quarter or more."""
    from panok_cv.heads import load_head
    from panok_cv.kernels import maps as map_kernel
    from panok_cv.maps import MapView, cell_corners
    from panok_cv.remap import perspective_matrix, view_rotation
    layout = load_head(eight_camera_layout(tmp_path / "eight.json") if head == "eight" else
                       "ladybug2" if head == "drifted" else head)
    m = LadybugRigModel((1024, 512), layout=layout)
    if head == "drifted":
        m = drifted(m, np.random.default_rng(5))
    views = [MapView(1024, 512, None, np.eye(3)),
             MapView(320, 240, np.linalg.inv(perspective_matrix((320, 240), 100.0)), view_rotation(20.0, 50.0))]
    proven = []
    for view in views:
        X, Y = cell_corners(view.w), cell_corners(view.h)
        cy, cx = [a.ravel() for a in np.meshgrid(np.arange(len(Y) - 1), np.arange(len(X) - 1), indexing="ij")]
        caps = map_kernel.cell_caps(X, Y, cx, cy, *view.kernel_arguments[:3], view.w, view.h)
        uu, vv = np.meshgrid(np.arange(view.w), np.arange(view.h))
        d = map_kernel.view_directions(uu.ravel(), vv.ravel(), *view.kernel_arguments)
        for depth in (0.6, 2.0, m.default_depth(), 1000.0):
            own = m.camera_of_point(depth * d).reshape(view.h, view.w)
            proof = rig_kernel.cap_owners(caps, depth, *m._kernel_constants())
            one = m.one_camera_cells(view, depth, X, Y)
            coarse = rig_kernel.sure_cap_cameras(caps, depth, *m._owner_cells(1 << 20)[:3])
            single = 0
            for i in range(len(cx)):
                pixels = own[Y[cy[i]]:Y[cy[i] + 1] + 1, X[cx[i]]:X[cx[i] + 1] + 1]
                for k in (proof[i], coarse[i], one[cy[i], cx[i]]):
                    assert k < 0 or np.all(pixels == k), (head, depth, view.w, cy[i], cx[i], k)
                single += pixels.min() == pixels.max()
            # of the cells in one camera, the share proven: by the owner cells alone, and with the caps
            proven.append((np.mean(coarse >= 0) * len(cx) / single, np.mean(one >= 0) * len(cx) / single))
    for before, after in proven:
        assert after > 0.7 and 1.0 - after < 0.75 * (1.0 - before), proven


def test_seam_margins_change_no_faster_than_their_bound():
    """kernels.rig._margin_lipschitz, the rate the owner cells' and map caps' proofs rest on: for unit
    axes and stitch origins up to a third of the sphere's radius, the margin score_j - score_m (score: cos
    of the angle between axis a_k and S - rho B_k) changes between nearby directions S by at most
    L[j, m] times their angle; and the bound is not loose by more than the stitch origins' terms."""
    rng = np.random.default_rng(8)
    for trial in range(20):
        n_cam = 6
        axis = rng.normal(size=(n_cam, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        rho_B = rng.normal(size=(n_cam, 3))
        rho_B *= rng.uniform(0.0, 0.33 if trial % 2 else 0.01, (n_cam, 1)) / np.linalg.norm(rho_B, axis=1, keepdims=True)
        L = rig_kernel._margin_lipschitz(axis, rho_B)
        s = rng.normal(size=(20000, 3))
        s /= np.linalg.norm(s, axis=1, keepdims=True)
        step = rng.normal(size=s.shape)
        step -= np.sum(step * s, axis=1, keepdims=True) * s
        step *= rng.uniform(1e-4, 0.05, (len(s), 1)) / np.linalg.norm(step, axis=1, keepdims=True)
        t = s + step
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        angle = np.arccos(np.clip(np.sum(s * t, axis=1), -1, 1))

        def scores(v):
            u = v[:, None, :] - rho_B[None]
            return np.einsum("nkc,kc->nk", u, axis) / np.linalg.norm(u, axis=2)
        ds = scores(t) - scores(s)
        for j in range(n_cam):
            for m in range(n_cam):
                if j != m:
                    rate = np.abs(ds[:, j] - ds[:, m]) / angle
                    assert rate.max() <= L[j, m], (trial, j, m, rate.max(), L[j, m])
                    if trial % 2 == 0:      # near-zero origins: the bound is |a_j - a_m| and little more
                        assert rate.max() > 0.9 * np.linalg.norm(axis[j] - axis[m]) - 0.05
