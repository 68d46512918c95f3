"""One contract test sweeping every registered model (the way mrcal and OpenCV test their models): round trips over the whole sphere
incl. seam and poles, jacobians against central differences, batch == single point, shapes and dtypes,
save/load."""
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.geometry import wrapped_pixel_error
from conftest import assert_same_text_and_numbers, random_directions, seam_and_pole_directions
import kmeans_reference


@pytest.fixture(scope="module")
def room():
    return pk.datasets.simulate_room(7, n_check=50)


@pytest.fixture(scope="module")
def fitted(room):
    out = {}
    for name in pk.model_names():
        m, _ = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model=name, ids=room.control.ids)
        out[name] = m
    return out


ALL = pk.model_names()


@pytest.mark.parametrize("name", ALL)
def test_registry_declares_names(name, fitted):
    cls = pk.model_class(name)
    assert cls.name == name and cls.description
    m = fitted[name]
    assert len(m.intrinsic_names()) == m.n_intrinsics == len(set(m.intrinsic_names()))
    assert list(m.parameters) == m.intrinsic_names()


@pytest.mark.parametrize("name", ALL)
def test_round_trip_over_sphere(name, fitted, rng):
    m = fitted[name]
    v = np.vstack([random_directions(rng, 3000), seam_and_pole_directions()])
    for depth in (0.8, 2.5, 20.0):
        p = v * depth
        dom = m.in_domain(p)
        q = m.project_head(p)
        ok = dom & np.all(np.isfinite(q), axis=1)
        # a DLT sees half the sphere; a non-central rig loses near points in seam gaps and at the nadir,
        # where no camera sees (15-18 % at 0.8 m since the seam rule ranks only the cameras that see a point)
        assert ok.mean() > {"dlt": 0.45, "ladybug-rig": 0.80}.get(name, 0.97), (name, ok.mean())
        o, d = m.unproject_head(q[ok])
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
        rel = p[ok] - o
        along = np.einsum("ij,ij->i", rel, d)
        assert np.all(along > 0), name
        off_ray = np.linalg.norm(rel - along[:, None] * d, axis=1)
        assert np.max(off_ray / depth) < 1e-9, (name, depth, np.max(off_ray / depth))
        # and the ray's point reprojects to the same pixel
        q2 = m.project_head(o + along[:, None] * d)
        # relative: the DLT sends points near its principal plane to pixels of 1e9
        err = wrapped_pixel_error(q2, q[ok], m.image_size[0]) / np.maximum(1.0, np.abs(q[ok]).max(axis=1) / 1e4)
        assert np.max(err) < 1e-7


@pytest.mark.parametrize("name", ALL)
def test_jacobian_against_central_differences(name, fitted, room):
    m = fitted[name]
    p = room.check.p_world[:25]
    _, J = m.projectPoints(p)
    assert J.shape == (2 * len(p), 6 + m.n_intrinsics)
    x0 = np.concatenate([m.rvec, m.tvec, m.intrinsics])
    num = np.zeros_like(J)
    for k in range(len(x0)):
        h = 1e-6 * max(1.0, abs(x0[k]))
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        qp = m.copy_with(xp[:3], xp[3:6], xp[6:]).project_world(p)
        qm = m.copy_with(xm[:3], xm[3:6], xm[6:]).project_world(p)
        d = qp - qm
        d[:, 0] = pk.geometry.wrap_du(d[:, 0], m.image_size[0])
        num[:, k] = (d / (2 * h)).ravel()
    scale = np.maximum(1.0, np.abs(num))
    assert np.max(np.abs(J - num) / scale) < 1e-4, name
    # pose-only jacobian equals the first 6 columns
    _, Jp = m.projectPoints(p, jacobian="pose")
    np.testing.assert_allclose(Jp, J[:, :6], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ALL)
def test_batch_equals_single_and_shapes(name, fitted, room):
    m = fitted[name]
    p = room.check.p_world[:20]
    batch, _ = m.projectPoints(p, jacobian=False)
    assert batch.shape == (20, 1, 2) and batch.dtype == np.float64
    for i in (0, 7, 19):
        single, _ = m.projectPoints(p[i:i + 1], jacobian=False)
        np.testing.assert_allclose(single[0], batch[i], atol=1e-9)
    for variant in (p.reshape(-1, 1, 3), p.reshape(1, -1, 3), p.astype(np.float32)):
        out, _ = m.projectPoints(variant, jacobian=False)
        tol = 1e-9 if variant.dtype == np.float64 else 1e-2
        np.testing.assert_allclose(out, m.projectPoints(variant.astype(np.float64).reshape(-1, 3), jacobian=False)[0], atol=tol)
    # module-level function: OpenCV argument order
    out, J = pk.projectPoints(p, m.rvec, m.tvec, m)
    np.testing.assert_allclose(out, batch)
    with pytest.raises(ValueError):
        m.projectPoints(p[:, :2])


@pytest.mark.parametrize("name", ALL)
def test_save_load_reproduces(name, fitted, room, tmp_path):
    m = fitted[name]
    path = tmp_path / "m.json"
    pk.save_model(m, path)
    m2 = pk.load_model(path)
    assert m2.name == name and m2.image_size == m.image_size
    np.testing.assert_allclose(m2.projectPoints(room.check.p_world, jacobian=False)[0],
                               m.projectPoints(room.check.p_world, jacobian=False)[0], rtol=0, atol=1e-12)
    # the same file on a second write (its numbers to their last digits: conftest)
    pk.save_model(m2, tmp_path / "m2.json")
    assert_same_text_and_numbers((tmp_path / "m2.json").read_text(), path.read_text())


@pytest.mark.parametrize("name", ALL)
def test_undistort_points_ideal_and_perspective(name, fitted, room):
    m = fitted[name]
    q = m.projectPoints(room.check.p_world, jacobian=False)[0]
    ideal = m.undistortPoints(q)
    assert ideal.shape == q.shape
    depth = None if m.central else m.default_depth()
    X = m.point_at_depth(q.reshape(-1, 2), depth)
    np.testing.assert_allclose(ideal.reshape(-1, 2), pk.geometry.pano_from_sphere(X, m.image_size), atol=1e-9)
    K = np.array([[500.0, 0, 400], [0, 500, 300], [0, 0, 1]])
    persp = m.undistortPoints(q, None, K, depth=depth).reshape(-1, 2)
    front = X[:, 2] > 0
    h = X[front] @ K.T
    np.testing.assert_allclose(persp[front], h[:, :2] / h[:, 2:], atol=1e-8)
    assert np.all(np.isnan(persp[~front]))


def test_the_registry_names_its_builtin_models_without_importing_them():
    import subprocess
    import sys
    from panok_cv.models import builtin_names
    assert builtin_names() == pk.model_names()[:len(builtin_names())]
    code = ("import sys; from panok_cv.cli import build_parser; build_parser().format_help(); "
            "heavy = [m for m in ('sklearn', 'scipy.optimize', 'numba', 'pycolmap', 'panok_cv.models.kmeans_grid') "
            "if m in sys.modules]; print(heavy); sys.exit(1 if heavy else 0)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr


@pytest.mark.parametrize("n", [5, 5000])   # one thread, and the parallel blocks
def test_equirect_kernel_is_the_equirectangular_projection(n):
    """kernels/equirect.py (projection, its jacobian, unprojection; projectPoints and project_head)
    against geometry.pano's numpy functions and rotation.chain_pose, the head centre and the polar axis
    included."""
    from panok_cv.geometry import pano, rotation
    from panok_cv.models.equirect import EquirectModel
    rng = np.random.default_rng(n)
    m = EquirectModel((2048, 1024), rvec=rng.normal(size=3), tvec=rng.normal(size=3))
    p = rng.normal(size=(n, 3)) * 3
    p_head = m.head_from_world(p)
    ref_q, ref_Jp = pano.pano_from_head(p_head, m.image_size, jacobian=True)
    ref_J = rotation.chain_pose(ref_Jp, rotation.rotation_and_jacobian(m.rvec)[1], p)
    assert np.max(np.abs(m.projectPoints(p, jacobian=False)[0].reshape(-1, 2) - ref_q)) < 1e-9
    assert np.max(np.abs(m.project_head(p_head) - ref_q)) < 1e-9
    qj, J = m.project_world(p, jacobian=True)
    assert np.max(np.abs(qj - ref_q)) < 1e-9
    np.testing.assert_allclose(J, ref_J, rtol=1e-10, atol=1e-10 * np.abs(ref_J).max())
    np.testing.assert_allclose(m.project_head(p_head, jacobian=True)[1], ref_Jp, rtol=1e-10,
                               atol=1e-10 * np.abs(ref_Jp).max())
    at_centre = EquirectModel((2048, 1024), tvec=(1.0, -2.0, 0.5))
    assert np.all(np.isnan(at_centre.projectPoints(np.array([[-1.0, 2.0, -0.5]]), jacobian=False)[0]))
    on_axis = at_centre.projectPoints(np.array([[-1.0, 0.0, -0.5], [-1.0, 2.0, -0.5]]), jacobian="pose")[1]
    assert np.all(np.isnan(on_axis))                        # the polar axis and the centre: NaN, as numpy
    # the unprojection's kernel: geometry.pano's bearings (the poles and the seam's edges included)
    qq = np.vstack([rng.uniform([-0.5, -0.5], [2047.5, 1023.5], (n, 2)), [[-0.5, -0.5], [2047.5, 1023.5]]])
    o, d = m.unprojectPoints(qq)
    assert not o.any() and np.max(np.abs(d - pano.sphere_from_pano(qq, m.image_size, radius=1.0))) < 1e-15


@pytest.mark.parametrize("n", [5, 5000])   # one thread, and the parallel blocks
def test_dlt_kernel_is_the_perspective_projection(n):
    """kernels/dlt.py (projection, pose and full jacobians, unprojection; projectPoints and project_head)
    against the perspective camera written out here and rotation.chain_pose, points behind the principal
    plane (the mirror point) and on it (infinite) included."""
    from panok_cv.geometry import rotation
    from panok_cv.models.dlt import DLTModel
    rng = np.random.default_rng(n)
    fx, fy, s, cx, cy = 900.0, 880.0, 3.0, 1030.0, 500.0
    m = DLTModel((2048, 1024), rvec=rng.normal(size=3), tvec=rng.normal(size=3), params=[fx, fy, s, cx, cy])
    p = rng.normal(size=(n, 3)) * 3
    p_head = m.head_from_world(p)
    X, Y, Z = p_head.T
    x, y = X / Z, Y / Z
    ref = np.column_stack([fx * x + s * y + cx, fy * y + cy])
    ref_Jp = np.zeros((n, 2, 3))
    ref_Jp[:, 0] = np.column_stack([fx / Z, s / Z, -(fx * x + s * y) / Z])
    ref_Jp[:, 1] = np.column_stack([np.zeros(n), fy / Z, -fy * y / Z])
    ref_Ji = np.zeros((n, 2, 5))
    ref_Ji[:, 0] = np.column_stack([x, np.zeros(n), y, np.ones(n), np.zeros(n)])
    ref_Ji[:, 1] = np.column_stack([np.zeros(n), y, np.zeros(n), np.zeros(n), np.ones(n)])
    ref_J = np.concatenate([rotation.chain_pose(ref_Jp, rotation.rotation_and_jacobian(m.rvec)[1], p), ref_Ji], axis=2)
    np.testing.assert_allclose(m.projectPoints(p, jacobian=False)[0].reshape(-1, 2), ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(m.project_head(p_head), ref, rtol=1e-9, atol=1e-9)
    assert (p_head[:, 2] < 0).any()
    for jacobian, cols in (("pose", 6), (True, 11)):
        qj, J = m.project_world(p, jacobian=jacobian)
        assert J.shape == (n, 2, cols)
        np.testing.assert_allclose(qj, ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(J, ref_J[:, :, :cols], rtol=1e-10, atol=1e-10 * np.abs(ref_J).max())
    _, Jp, Ji = m.project_head(p_head, jacobian=True)
    np.testing.assert_allclose(np.concatenate([Jp, Ji], axis=2), np.concatenate([ref_Jp, ref_Ji], axis=2),
                               rtol=1e-10, atol=1e-10 * np.abs(ref_J).max())
    # the unprojection's kernel: K^-1 (u, v, 1), normalised, and back through the projection
    qq = rng.uniform([-0.5, -0.5], [2047.5, 1023.5], (n, 2))
    o, d = m.unprojectPoints(qq)
    ref_d = np.column_stack([qq, np.ones(n)]) @ np.linalg.inv(m.K()).T
    assert not o.any() and np.max(np.abs(d - ref_d / np.linalg.norm(ref_d, axis=1, keepdims=True))) < 1e-15
    np.testing.assert_allclose(m.project_head(d), qq, atol=1e-9)
    on_plane = DLTModel((2048, 1024), params=[fx, fy, s, cx, cy])   # the head pose: Z = 0 below
    q0 = on_plane.projectPoints(np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]]), jacobian=False)[0].reshape(-1, 2)
    assert np.isinf(q0[0]).all() and np.isnan(q0[1]).all()        # on the plane: infinite; the centre: 0/0


def test_kmeans_grid_kernels_from_the_nodes_and_the_table_equal_the_numpy_reference(fitted, rng):
    """kmeans-grid's kernels read a cell from the table once its values are reused, and compute it from
    the nodes before (a fit's evaluations): both the model of tests/kmeans_reference.py (numpy, plain
    iterations), in projection and unprojection, at random points, the seams and the poles."""
    m = fitted["kmeans-grid"].copy_with()                   # new values: no table yet
    W, H = m.image_size
    p = np.vstack([random_directions(rng, 1800) * rng.uniform(0.8, 20.0, (1800, 1)),
                   seam_and_pole_directions() * 3.0])
    q = rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (1800, 2))
    q_ref = kmeans_reference.project_head(m, p)
    o_ref, d_ref = kmeans_reference.unproject_head(m, q)
    q_nodes, (o_nodes, d_nodes) = m.project_head(p), m.unproject_head(q)     # fewer than 4096 points: from the nodes
    assert "table_key" not in m._cache
    q_table, (o_table, d_table) = m.project_head(p), m.unproject_head(q)     # then they pay for the table
    assert "table_key" in m._cache
    from panok_cv.models.kmeans_grid import table_directions
    reference_table = kmeans_reference.node_weights(m, table_directions()) @ m.intrinsics.reshape(-1, 6)
    np.testing.assert_allclose(m.table(), reference_table, rtol=0, atol=1e-15)
    for q_kernel in (q_nodes, q_table):
        assert np.max(wrapped_pixel_error(q_kernel, q_ref, W)) < 1e-9
    for o, d in ((o_nodes, d_nodes), (o_table, d_table)):
        assert np.max(np.abs(d - d_ref)) < 1e-12 and np.max(np.abs(o - o_ref)) < 1e-12


def test_kmeans_grid_unprojection_starts_near_its_answers_and_lands_on_the_same_ones(fitted, rng):
    """Through the table, kmeans-grid's unprojection starts each pixel's fixed point from the start
    offsets (kernels.kmeans_grid.start_cells): the answers are those from the pixel's own bearing (to the
    fixed point's tolerance) at random pixels, the poles' rows, the longitude seam and pixels outside the
    panorama, whose block starts from the bearings, not the pixels' longitude and latitude (the same
    answers); and the starts are near: after one evaluation most pixels are done, none from the bearing."""
    from panok_cv.kernels import kmeans_grid as grid_kernel
    from panok_cv.models.kmeans_grid import UNPROJECTION_ITERATIONS
    m = fitted["kmeans-grid"].copy_with()
    W, H = m.image_size
    m.unproject_head(rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (5000, 2)))   # the table and its starts
    args, nodal = m._kernel_args(5000)
    starts = m._cache["starts"]
    edges = [[u, v] for u in (-0.5, 0.0, W / 2 - 0.5, W - 0.5, W - 0.5 + 1e-9)
             for v in (-0.5, -0.25, 0.0, 1.0, H - 1.0, H - 0.5)]
    outside = [[-3.0 * W, 10.0], [2.5 * W, H / 3], [W / 3, -2.0], [W / 4, H + 3.0],
               [W / 4, 1.5 * H], [W / 5, -0.7 * H]]                   # the last two: bearings past a pole
    q = np.vstack([rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (4000, 2)), edges, outside])
    o_from, d_from = grid_kernel.unproject(q, *args, UNPROJECTION_ITERATIONS, nodal)
    o_near, d_near = grid_kernel.unproject(q, *args, UNPROJECTION_ITERATIONS, nodal, starts)
    np.testing.assert_allclose(d_near, d_from, rtol=0, atol=1e-12)
    np.testing.assert_allclose(o_near, o_from, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m.unproject_head(q)[1], d_near)          # the model's calls take them
    at = np.arange(0, 4000, 400)        # an outside pixel in every block: its block starts from the bearings
    mixed = np.insert(q[:4000], at, outside[0], axis=0)
    d_mixed = grid_kernel.unproject(mixed, *args, UNPROJECTION_ITERATIONS, nodal, starts)[1]
    np.testing.assert_allclose(np.delete(d_mixed, at + np.arange(len(at)), axis=0), d_near[:4000],
                               rtol=0, atol=1e-12)
    d_three = grid_kernel.unproject(np.array(outside), *args, 3, nodal, starts)[1]   # done within three
    np.testing.assert_allclose(d_three, d_near[-len(outside):], rtol=0, atol=1e-12)
    one_from = grid_kernel.unproject(q, *args, 1, nodal)[1]
    one_near = grid_kernel.unproject(q, *args, 1, nodal, starts)[1]
    done = lambda d: np.mean(np.max(np.abs(d - d_near), axis=1) < 1e-12)
    assert done(one_near) > 0.5 and done(one_from) < 0.05, (done(one_near), done(one_from))
    changed = m.copy_with(intrinsics=m.intrinsics * 1.5)                 # new values: new table, new starts
    changed.unproject_head(np.repeat(q, 2, axis=0))
    assert changed._cache["starts"] is not starts
    np.testing.assert_allclose(changed.unproject_head(q)[1], kmeans_reference.unproject_head(changed, q)[1],
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ALL)
def test_points_and_pixels_a_model_cannot_take_come_back_nan(name, fitted, rng):
    """Room points whose head-frame coordinates are NaN, infinite or beyond kernels.pose.MAX_COORDINATE (the
    squares of their norm would overflow), and pixels that are not finite (or, on a panorama, beyond the
    angles sincos takes), come back as NaN rows from every model: pixels, pose and full jacobians, ray
    origins and directions; before and after the model's kernel data is built (kmeans-grid's cells from the
    nodes and from its table); the other rows as without them. (kmeans-grid's kernels read the table cell
    at such a point's coordinates: outside the table, they crashed the process.)"""
    m0 = fitted[name]
    W, H = m0.image_size
    good_p = random_directions(rng, 300) * rng.uniform(0.8, 20.0, (300, 1))
    bad_p = np.array([[np.nan, 1, 1], [1, np.inf, 1], [1, 1, -np.inf], [1e200, 1, 1], [1, -1e300, 1]])
    good_q = rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (300, 2))
    bad_q = np.array([[np.nan, 3], [5, np.nan], [np.inf, 3], [5, -np.inf]] +
                     ([[1e300, 3], [5, -1e300]] if m0.panorama_pixels else []))
    p, q = np.vstack([good_p[:150], bad_p, good_p[150:]]), np.vstack([good_q[:150], bad_q, good_q[150:]])
    bad_rows_p, bad_rows_q = np.arange(150, 150 + len(bad_p)), np.arange(150, 150 + len(bad_q))
    for built in (False, True):
        m = m0.copy_with()                                   # new values: nothing built
        if built:                                            # the kernels' data (cells, table) built
            m.projectPoints(np.repeat(good_p, 20, axis=0), jacobian=False)
            m.unprojectPoints(np.repeat(good_q, 20, axis=0))
        for jacobian in (False, "pose", True):
            q_all, J_all = m.projectPoints(p, jacobian=jacobian)
            q_ref, J_ref = m.projectPoints(good_p, jacobian=jacobian)
            q_all = q_all.reshape(-1, 2)
            assert np.isnan(q_all[bad_rows_p]).all(), (name, built, jacobian)
            assert not m.in_domain(m.head_from_world(p)[bad_rows_p]).any()
            np.testing.assert_allclose(np.delete(q_all, bad_rows_p, axis=0), q_ref.reshape(-1, 2), rtol=0, atol=1e-9)
            if jacobian:
                J_all = J_all.reshape(len(p), 2, -1)
                assert np.isnan(J_all[bad_rows_p]).all(), (name, built, jacobian)
                J_good = np.delete(J_all, bad_rows_p, axis=0).reshape(J_ref.shape)
                np.testing.assert_allclose(J_good, J_ref, rtol=1e-9, atol=1e-9 * np.nanmax(np.abs(J_ref)))
        o, d = m.unprojectPoints(q)
        o_ref, d_ref = m.unprojectPoints(good_q)
        assert np.isnan(o[bad_rows_q]).all() and np.isnan(d[bad_rows_q]).all(), (name, built)
        np.testing.assert_allclose(np.delete(d, bad_rows_q, axis=0), d_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.delete(o, bad_rows_q, axis=0), o_ref, rtol=0, atol=1e-12)
    if not m0.panorama_pixels:                               # a perspective camera's pixel that far is a direction
        d = m0.unprojectPoints(np.array([[1e300, 3.0], [5.0, -1e300]]))[1]
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)


def near_cell_edges(rng, n):
    """n unit directions within 1e-7 to 1e-4 table steps of an edge of kmeans-grid's table cells (half of
    them near a latitude line, half near a longitude line; either side)."""
    from panok_cv.models.kmeans_grid import table_shape, TABLE_STEP_DEG
    n_lon, n_lat = table_shape()
    zu, zv = rng.uniform(0, n_lon, n), rng.uniform(2, n_lat - 3, n)
    off = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-7, -4, n)
    on_lat = rng.random(n) < 0.5
    zu, zv = np.where(on_lat, zu, np.round(zu) + off), np.where(on_lat, np.round(zv) + off, zv)
    lon, lat = np.deg2rad(TABLE_STEP_DEG) * zu - np.pi, np.deg2rad(TABLE_STEP_DEG) * zv - 0.5 * np.pi
    return np.column_stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)])


def test_kmeans_grid_kernels_solve_their_fixed_points_to_rounding(fitted, rng):
    """The kernels stop where a bound of the residual after Newton's step is below the tolerance and the
    step stays in its table cell, without evaluating that point (kernels.kmeans_grid._newton_step): their
    answers must still solve the equations to rounding, checked through the table in numpy, at random
    pixels, at the seams and poles and where the answer is a hair from a cell's edge. (A bound 1e4 times
    too loose leaves 3e-13 rad; without the cell test the edges' answers err 1e-9 to 3e-9 rad, 3e-7 px.) The
    cells they read: the table's bilinear polynomials, each row from a cache line."""
    from panok_cv.geometry import pano
    from panok_cv.models.kmeans_grid import table_shape
    m = fitted["kmeans-grid"].copy_with()
    m.table()
    cells = m._cache["cells"]                                # rows of 192 bytes from a cache line: three lines each
    assert cells.ctypes.data % 64 == 0 and cells.strides[0] == 192
    t = m.table().reshape(table_shape()[::-1] + (6,))       # a cell's polynomial at its corners (0, 0) and (1, 1)
    np.testing.assert_allclose(cells[:, 0::4], t[:-1].reshape(-1, 6), rtol=0, atol=1e-17)
    np.testing.assert_allclose(cells.reshape(-1, 6, 4).sum(axis=2), np.roll(t, -1, axis=1)[1:].reshape(-1, 6),
                               rtol=0, atol=1e-15)
    W, H = m.image_size
    edges = near_cell_edges(rng, 10000)
    q = np.vstack([rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (10000, 2)),
                   pano.pano_from_head(edges + kmeans_reference.field(m, edges)[1], m.image_size),
                   pano.pano_from_sphere(seam_and_pole_directions(), m.image_size)])
    o, v = m.unproject_head(q)
    _, t, o_at_v = kmeans_reference.field(m, v)              # numpy, bilinear in the same table
    s = (v + t) / np.linalg.norm(v + t, axis=1, keepdims=True)
    bearing = pano.sphere_from_pano(q, m.image_size, radius=1.0)
    assert np.max(np.linalg.norm(np.cross(s, bearing), axis=1)) < 3e-14     # v + t(v) parallel to the bearing
    assert np.max(np.abs(o - o_at_v)) < 1e-14
    p = o + rng.uniform(0.5, 30.0, (len(o), 1)) * v
    v_np = kmeans_reference.direction(m, p)                  # v = normalize(p - o(v)), iterated in numpy
    _, t_np, _ = kmeans_reference.field(m, v_np)
    q_kernel, q_numpy = m.project_head(p), pano.pano_from_head(v_np + t_np, m.image_size)
    away = np.abs(v_np[:, 1]) < np.sin(np.deg2rad(80))     # (nearer a pole a pixel's u is 1/cos(lat) as sensitive)
    assert np.max(wrapped_pixel_error(q_kernel, q_numpy, W)[away]) < 3e-11
    assert np.max(np.abs(q_kernel[:, 1] - q_numpy[:, 1])) < 3e-11


def test_kmeans_grid_jacobians_equal_the_numpy_chain(fitted, rng):
    """kmeans-grid's pose jacobian and full one (kernels.kmeans_grid.jacobian), through the table and from
    the nodes (a fit's), against tests/kmeans_reference.py's numpy chain: the pixels and every column (the
    nodes' t and o columns: their Gaussian weights at the cell's corners, bilinearly), points at the seam
    and the poles among them."""
    from panok_cv.geometry import rotation
    m = fitted["kmeans-grid"].copy_with()
    p = np.vstack([random_directions(rng, 2000) * rng.uniform(0.8, 20.0, (2000, 1)), seam_and_pole_directions() * 3.0])
    R, dR, _ = m._pose()
    q_ref, J_p, J_i = kmeans_reference.project_head(m, m.head_from_world(p), jacobian=True)
    J_ref = np.concatenate([rotation.chain_pose(J_p, dR, p), J_i], axis=2)
    assert np.all(np.isfinite(J_ref)) and J_ref.shape == (len(p), 2, 6 + m.n_intrinsics)
    scale_pose, scale_nodes = np.abs(J_ref[:, :, :6]).max(), np.abs(J_ref[:, :, 6:]).max()
    for built in (False, True):
        if built:
            m.table()
        q, J = m.project_world(p, jacobian=True)
        assert ("table_key" in m._cache) == built
        q_pose, J_pose = m.project_world(p, jacobian="pose")
        assert np.max(wrapped_pixel_error(q, q_ref, m.image_size[0])) < 1e-9
        assert np.max(wrapped_pixel_error(m.project_world(p), q_ref, m.image_size[0])) < 1e-9
        np.testing.assert_allclose(J[:, :, :6], J_ref[:, :, :6], rtol=1e-8, atol=1e-8 * scale_pose)
        np.testing.assert_allclose(J[:, :, 6:], J_ref[:, :, 6:], rtol=1e-8, atol=1e-8 * scale_nodes)
        np.testing.assert_array_equal(J_pose, J[:, :, :6])
        np.testing.assert_array_equal(q_pose, q)


def test_kmeans_grid_table_is_built_once_calls_reuse_its_values(fitted, rng):
    """A script that projects or unprojects one point a call, or refines a pose through pose-jacobian
    calls, runs in the kernels from the nodes (a few us a point) until its calls with the same values
    have asked for BUILD_AFTER_POINTS points (the table's rent-or-buy), then through the table; the
    answers of both the same model's. A fit's evaluations each have new values: they never build it."""
    from panok_cv.models.base import BUILD_AFTER_POINTS
    m = fitted["kmeans-grid"].copy_with()
    p = random_directions(rng, 64) * rng.uniform(0.8, 20.0, (64, 1))
    q_nodes = np.vstack([m.projectPoints(p[i:i + 1], jacobian=False)[0][:, 0] for i in range(len(p))])
    assert "table_key" not in m._cache
    q_nodes_batch = m.projectPoints(p, jacobian=False)[0][:, 0]
    np.testing.assert_array_equal(q_nodes, q_nodes_batch)         # a point's answer is its own: any batch
    u = m.copy_with()
    rays_nodes = [u.unprojectPoints(q_nodes[i:i + 1]) for i in range(len(p))]
    j = m.copy_with()
    calls = [j.projectPoints(p[:16], jacobian="pose") for _ in range(BUILD_AFTER_POINTS // 16 - 1)]
    for model in (m, u, j):
        assert "table_key" not in model._cache
    j.projectPoints(p[:16], jacobian="pose")
    m.projectPoints(np.repeat(p, BUILD_AFTER_POINTS // len(p), axis=0), jacobian=False)
    u.unprojectPoints(np.repeat(q_nodes, BUILD_AFTER_POINTS // len(p), axis=0))
    for model in (m, u, j):
        assert "table_key" in model._cache
    assert np.max(wrapped_pixel_error(q_nodes, m.projectPoints(p, jacobian=False)[0][:, 0], m.image_size[0])) < 1e-9
    o, d = u.unprojectPoints(q_nodes)
    np.testing.assert_allclose(np.vstack([r[1] for r in rays_nodes]), d, atol=1e-12)
    np.testing.assert_allclose(np.vstack([r[0] for r in rays_nodes]), o, atol=1e-12)
    (q0, J0), (q1, J1) = calls[0], j.projectPoints(p[:16], jacobian="pose")
    assert np.max(wrapped_pixel_error(q0[:, 0], q1[:, 0], m.image_size[0])) < 1e-9
    np.testing.assert_allclose(J1, J0, rtol=1e-8, atol=1e-8 * np.abs(J0).max())


@pytest.mark.parametrize("name", pk.model_names())
def test_projectpoints_in_batch_blocks_equals_one_call(fitted, rng, name, monkeypatch):
    """projectPoints splits large calls into blocks of the model's batch_points (its working memory stays
    constant in N; the rig and a built kmeans-grid take large ones): the pixels and pose jacobians of
    blocks are those of one call, to the bit (each point's answer is its own)."""
    m = fitted[name].copy_with()
    p = np.vstack([random_directions(rng, 5000) * rng.uniform(0.8, 20.0, (5000, 1)), seam_and_pole_directions() * 3.0])
    m.projectPoints(p, jacobian=False)                       # derived kernel data (cells, table) built first
    q_one, J_one = m.projectPoints(p, jacobian="pose")
    q_plain = m.projectPoints(p, jacobian=False)[0]
    monkeypatch.setattr(type(m), "batch_points", 999)
    q_blocks, J_blocks = m.projectPoints(p, jacobian="pose")
    assert np.array_equal(q_blocks, q_one, equal_nan=True) and np.array_equal(J_blocks, J_one, equal_nan=True)
    assert np.array_equal(m.projectPoints(p, jacobian=False)[0], q_plain, equal_nan=True)
