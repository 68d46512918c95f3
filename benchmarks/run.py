"""panok_cv benchmarks: ratios against the libraries a user would otherwise call, in one process run.

Run: .venv/bin/python benchmarks/run.py [--quick]   (writes benchmarks/RESULTS.md)

Every timing is the median of repeats, the candidates interleaved (A B C A B C ...) so that load on the
machine falls on all of them alike. Each section starts SETTLE_S seconds after the one before (after a
garbage collection): the projection section allocates and frees gigabytes (the full jacobians at 1e6
points, 6.5 GB for kmeans-grid's), and on the README's virtual machine the calls right after that ran
slower while the system took the memory back (kmeans-grid's 1000-pixel unprojection 0.94-1.08x cv2 in
three runs straight after, 0.88-0.91x in three after a 3 s pause; developer session 23). Not part of
the test suite.
"""
import argparse
import gc
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np

import panok_cv as pk
from panok_cv.errors import PanokWarning

warnings.simplefilter("ignore", PanokWarning)
HERE = Path(__file__).resolve().parent
SETTLE_S = 3.0


MINIMA = {}   # name -> the fastest repeat of the last median_times call (cv2.fisheye's times are bimodal)


def median_times(candidates, repeats, warmup=1):
    """{name: median seconds} of zero-argument callables, interleaved, after ``warmup`` calls of each (the
    steady state: a model builds its kernel data once its calls reach 4096 points); the fastest repeats in
    MINIMA."""
    for fn in candidates.values():
        for _ in range(warmup):
            fn()
    times = {n: [] for n in candidates}
    for _ in range(repeats):
        for n, fn in candidates.items():
            t0 = time.perf_counter()
            fn()
            times[n].append(time.perf_counter() - t0)
    MINIMA.clear()
    MINIMA.update({n: float(np.min(v)) for n, v in times.items()})
    return {n: float(np.median(v)) for n, v in times.items()}


def room_points(n, rng, room):
    """n room points spread over the bundled room's directions and depths (check points, jittered)."""
    idx = rng.integers(0, len(room.check.p_world), n)
    return room.check.p_world[idx] + rng.normal(0, 0.05, (n, 3))


# the references: a 768 x 1024 fisheye (OpenCV, pycolmap) and the ideal equirectangular panorama
# (pycolmap EQUIRECTANGULAR, mrcal LENSMODEL_LONLAT) of the room's size
FISH_K = np.array([[462.0, 0, 383.5], [0, 462.0, 511.5], [0, 0, 1]])
FISH_D = np.array([0.01, -0.002, 0.0005, 0.0])


def equirect_references(W, H):
    """(pycolmap EQUIRECTANGULAR camera, mrcal LONLAT intrinsics) of a W x H panorama."""
    import pycolmap
    return (pycolmap.Camera(model="EQUIRECTANGULAR", width=W, height=H, params=[W, H]),
            np.array([W / (2 * np.pi), H / np.pi, W / 2 - 0.5, H / 2 - 0.5]))


FULL_JACOBIAN_MAX_N = 1_000_000          # the full jacobian alone is gigabytes at 1e7
SLOW_JACOBIAN_MAX_N = 100_000            # kmeans-grid's full jacobian: 2 x 6 (k + 1) float64 a point (9.6 KB, 99 nodes): 1 GB at 1e5


def bench_projection(models, room, sizes, repeats, rng):
    import mrcal
    import pycolmap
    W, H = room.image_size
    rows = []
    fish_K, fish_D = FISH_K, FISH_D
    eq_cam, lonlat = equirect_references(W, H)
    fish_cam = pycolmap.Camera(model="OPENCV_FISHEYE", width=768, height=1024, params=[462, 462, 383.5, 511.5, 0.01, -0.002, 0.0005, 0])
    for n in sizes:
        p = room_points(n, rng, room)
        m0 = models["equirect"]
        R = cv2.Rodrigues(m0.rvec.reshape(3, 1))[0]
        p_cam = p @ R.T + m0.tvec
        front = p_cam[p_cam[:, 2] > 0.2]
        cands = {
            "cv2.fisheye.projectPoints": lambda: cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), m0.rvec, m0.tvec, fish_K, fish_D),
            "cv2.omnidir.projectPoints": lambda: cv2.omnidir.projectPoints(p.reshape(-1, 1, 3), m0.rvec.reshape(3, 1), m0.tvec.reshape(3, 1), fish_K, 1.0, fish_D),
            "pycolmap EQUIRECTANGULAR img_from_cam": lambda: eq_cam.img_from_cam(p_cam),
            "pycolmap OPENCV_FISHEYE img_from_cam": lambda: fish_cam.img_from_cam(front),
            "mrcal.project LONLAT": lambda: mrcal.project(p_cam, "LENSMODEL_LONLAT", lonlat),
        }
        full = {"cv2.fisheye.projectPoints": cands["cv2.fisheye.projectPoints"]}
        for name, m in models.items():
            cands[f"panok {name}"] = (lambda m=m: m.projectPoints(p, jacobian=False))
            cands[f"panok {name} jacobian=pose"] = (lambda m=m: m.projectPoints(p, jacobian="pose"))
            if n <= (SLOW_JACOBIAN_MAX_N if name == "kmeans-grid" else FULL_JACOBIAN_MAX_N):
                full[f"panok {name} full jacobian"] = (lambda m=m: m.projectPoints(p, jacobian=True))
        # two groups, each interleaved with its own cv2 reference: the full jacobians (up to 10-20x
        # longer, freeing megabytes a call) would otherwise leave whatever runs next in a cold machine
        for group in (cands, full):
            t = median_times(group, repeats if n < 1e6 else 5 if n < 1e7 else 3, warmup=5 if n < 4096 else 1)
            base, base_min = t["cv2.fisheye.projectPoints"], MINIMA["cv2.fisheye.projectPoints"]
            for k, v in t.items():
                if group is full and k == "cv2.fisheye.projectPoints":
                    continue
                per = v / (len(front) if "OPENCV_FISHEYE img" in k else n) * 1e9
                rows.append({"what": "project", "n": n, "name": k, "ns_per_point": per,
                             "ratio_to_cv2_fisheye": v / base, "ratio_of_fastest": MINIMA[k] / base_min})
        del p, p_cam, front
    return rows


def bench_unprojection(models, room, sizes, repeats, rng):
    import mrcal
    W, H = room.image_size
    rows = []
    fish_K, fish_D = FISH_K, FISH_D
    eq_cam, lonlat = equirect_references(W, H)
    for n in sizes:
        q = np.column_stack([rng.uniform(-0.5, W - 0.5, n), rng.uniform(-0.5, H - 0.5, n)])
        qf = np.column_stack([rng.uniform(0, 767, n), rng.uniform(0, 1023, n)]).reshape(-1, 1, 2)
        cands = {"cv2.fisheye.undistortPoints": lambda: cv2.fisheye.undistortPoints(qf, fish_K, fish_D),
                 "pycolmap EQUIRECTANGULAR cam_ray_from_img": lambda: eq_cam.cam_ray_from_img(q + 0.5),
                 "mrcal.unproject LONLAT": lambda: mrcal.unproject(q, "LENSMODEL_LONLAT", lonlat)}
        for name, m in models.items():
            cands[f"panok {name} unprojectPoints"] = (lambda m=m: m.unprojectPoints(q))
        t = median_times(cands, repeats if n < 1e6 else 5 if n < 1e7 else 3, warmup=5 if n < 4096 else 1)
        base = t["cv2.fisheye.undistortPoints"]
        for k, v in t.items():
            rows.append({"what": "unproject", "n": n, "name": k, "ns_per_point": v / n * 1e9, "ratio_to_cv2_fisheye": v / base})
    return rows


def bench_maps(models, room, repeats):
    W, H = room.image_size
    K_f, D_f = FISH_K, FISH_D
    K_out = np.array([[400.0, 0, 511.5], [0, 400.0, 511.5], [0, 0, 1]])
    rows = []
    cands = {"cv2.fisheye.initUndistortRectifyMap 1024x1024":
             lambda: cv2.fisheye.initUndistortRectifyMap(K_f, D_f, np.eye(3), K_out, (1024, 1024), cv2.CV_32FC1)}
    for name, m in models.items():
        cands[f"panok {name} corrected pano {W}x{H}"] = (lambda m=m: m.initUndistortRectifyMap(None, None, (W, H), cv2.CV_32FC1))
        cands[f"panok {name} perspective 1024x1024"] = (lambda m=m: m.initUndistortRectifyMap(None, K_out, (1024, 1024), cv2.CV_32FC1))
    t = median_times(cands, repeats)
    base = t["cv2.fisheye.initUndistortRectifyMap 1024x1024"] / (1024 * 1024)
    for k, v in t.items():
        px = W * H if "corrected" in k else 1024 * 1024
        rows.append({"what": "map", "n": px, "name": k, "ns_per_point": v / px * 1e9, "ratio_to_cv2_fisheye": v / px / base})
    m1, m2 = models["ladybug-rig"].initUndistortRectifyMap(None, None, (W, H), cv2.CV_32FC1)
    img = np.random.default_rng(0).integers(0, 255, (H, W, 3), np.uint8)
    t = median_times({"cv2.remap 2048x1024 RGB": lambda: cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)}, repeats)
    rows.append({"what": "map", "n": W * H, "name": "cv2.remap with the maps", "ns_per_point": t["cv2.remap 2048x1024 RGB"] / (W * H) * 1e9,
                 "ratio_to_cv2_fisheye": float("nan")})
    return rows


def bench_calibrate(repeats, sizes):
    from panok_cv.datasets import simulate_room
    from panok_cv.kmeans import kmeans_segmentation
    from panok_cv.photogrammetry import dlt_solve
    rows = []
    room = pk.datasets.ladybug2_room()
    p, q = room.control.p_world, room.control.q
    cands = {f"calibrate {n} (92 points)": (lambda n=n: pk.calibrate(p, q, room.image_size, model=n)) for n in pk.model_names()}
    cands["calibrate auto (5-fold CV over all models, 92 points)"] = lambda: pk.calibrate(p, q, room.image_size)
    for k, v in median_times(cands, repeats).items():
        rows.append({"what": "calibrate", "n": 92, "name": k, "seconds": v})
    for n in sizes:
        big = simulate_room(7, n_check=n)
        P, Q = big.check.p_world, big.check.q
        feats = np.random.default_rng(0).normal(size=(n, 3))
        cands = {f"K-Means k=11 ({n} points)": lambda: kmeans_segmentation(feats, 11, replicates=3),
                 f"DLT ({n} points)": lambda: dlt_solve(P, Q),
                 f"calibrate equirect ({n} points)": lambda: pk.calibrate(P, Q, big.image_size, model="equirect"),
                 f"calibrate ladybug-rig ({n} points)": lambda: pk.calibrate(P, Q, big.image_size, model="ladybug-rig")}
        for k, v in median_times(cands, max(1, repeats // 2)).items():
            rows.append({"what": "calibrate", "n": n, "name": k, "seconds": v})
    return rows


PEAK_CHILD = """
import sys, tracemalloc, numpy as np, warnings
import panok_cv as pk
warnings.simplefilter('ignore')
room = pk.datasets.ladybug2_room()
m = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model=sys.argv[1])[0]
n = int(sys.argv[2])
p = np.random.default_rng(0).normal(size=(n, 3)) * 3.0
tracemalloc.start()   # numpy reports its buffers to tracemalloc
q, _ = m.projectPoints(p, jacobian=False)
_, peak = tracemalloc.get_traced_memory()
print(peak)
"""


COMPILE_CHILD = """
import sys, time, numpy as np, warnings
import panok_cv as pk
warnings.simplefilter('ignore')
room = pk.datasets.ladybug2_room()
t0 = time.perf_counter()
models = {n: pk.calibrate(room.control.p_world, room.control.q, room.image_size, model=n)[0] for n in ('equirect', 'kmeans-grid')}
rig = pk.calibrate(room.control.p_world, room.control.q, room.image_size, model='ladybug-rig')[0]
p = room.check.p_world[:5000]
rig.projectPoints(p, jacobian=False); rig.projectPoints(p, jacobian='pose'); rig.unprojectPoints(room.check.q[:10])
for m in models.values():
    m.projectPoints(p, jacobian=False); m.unprojectPoints(room.check.q[:10])
print(time.perf_counter() - t0)
"""


def bench_compile():
    """Seconds of the first fits, projections and unprojections of every compiled model in a new process,
    with an empty kernel cache (NUMBA_CACHE_DIR: they compile) and with the cache."""
    import tempfile
    rows = []
    with tempfile.TemporaryDirectory() as empty:
        for label, env in (("nothing cached (compiles, writes the cache)", {"NUMBA_CACHE_DIR": empty}),
                           ("cached (a second process)", {"NUMBA_CACHE_DIR": empty})):
            out = subprocess.run([sys.executable, "-c", COMPILE_CHILD], capture_output=True, text=True,
                                 env={**os.environ, **env})
            rows.append({"what": "compile", "n": 0, "name": label, "seconds": float(out.stdout.strip().splitlines()[-1])})
    return rows


def bench_memory(n=10_000_000):
    rows = []
    for name in pk.model_names():
        out = subprocess.run([sys.executable, "-c", PEAK_CHILD, name, str(n)], capture_output=True, text=True)
        try:
            extra = int(out.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            extra = -1
        io_bytes = n * 2 * 8  # the (N,1,2) output (the input was allocated before tracing)
        rows.append({"what": "memory", "n": n, "name": f"panok {name} projectPoints", "bytes_beyond_io": extra - io_bytes,
                     "bytes_io": io_bytes})
    return rows


def processor_name():
    """The processor's model name (/proc/cpuinfo on Linux, else platform's)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine():
    import mrcal
    import numba
    import pycolmap
    import scipy
    import sklearn
    return {"processor": processor_name(), "machine": platform.machine(), "cores": os.cpu_count(),
            "numba threads": numba.get_num_threads(), "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "scipy": scipy.__version__, "opencv": cv2.__version__,
            "pycolmap": pycolmap.__version__, "mrcal": getattr(mrcal, "__version__", "2.5"),
            "scikit-learn": sklearn.__version__}


def targets(rows):
    """Issue "One exact compiled kernel per model"'s acceptance against this run."""
    def pick(what, name, n=None):
        return [r for r in rows if r["what"] == what and r["name"] == name and (n is None or r["n"] == n)]
    sizes = sorted({r["n"] for r in rows if r["what"] == "project" and r["n"] <= 1_000_000})
    got = []
    for name, limit in (("ladybug-rig", 1.0), ("kmeans-grid", 1.0), ("equirect", 0.5), ("dlt", 0.5)):
        worst = max((pick("project", f"panok {name}", n)[0]["ratio_to_cv2_fisheye"] for n in sizes
                     if pick("project", f"panok {name}", n)), default=float("nan"))
        got.append((f"{name} projectPoints, worst of N = {', '.join(f'{n:.0e}' for n in sizes)} (<= {limit}x)", worst, limit))
    for name in ("ladybug-rig", "kmeans-grid"):
        worst = max((pick("project", f"panok {name} jacobian=pose", n)[0]["ratio_to_cv2_fisheye"] for n in sizes
                     if pick("project", f"panok {name} jacobian=pose", n)), default=float("nan"))
        got.append((f"{name} jacobian='pose', worst N (<= 1.5x)", worst, 1.5))
        un = [r["ratio_to_cv2_fisheye"] for r in rows if r["what"] == "unproject" and r["name"] == f"panok {name} unprojectPoints"]
        got.append((f"{name} unprojectPoints, worst N (<= 1.0x cv2.fisheye.undistortPoints)", max(un, default=float("nan")), 1.0))
    got += [(f"{r['name'][len('panok '):]} map per pixel (<= 1.0x cv2.fisheye.initUndistortRectifyMap)",
             r["ratio_to_cv2_fisheye"], 1.0) for r in rows if r["what"] == "map" and r["name"].startswith("panok")]
    auto = [r["seconds"] for r in rows if r["what"] == "calibrate" and r["name"].startswith("calibrate auto")]
    lines = ["## Targets (issue: one exact compiled kernel per model)", "", "| target | this run | met |", "|---|---|---|"]
    lines += [f"| {t} | {v:.2f}x | {'yes' if v <= lim else 'no'} |" for t, v, lim in got]
    if auto:
        lines.append(f"| calibrate auto on 92 points (<= 2 s) | {auto[0]:.2f} s | {'yes' if auto[0] <= 2.0 else 'no'} |")
    return lines + [""]


def markdown(info, rows):
    lines = ["# panok_cv benchmark results", "", "Written by `benchmarks/run.py` in one process run; medians of "
             "interleaved repeats.", "", "Machine and libraries: " + ", ".join(f"{k} {v}" for k, v in info.items()), ""]
    lines += targets(rows)
    lines += ["Every panok projection, jacobian and unprojection is exact (compiled kernels, docs/kernels.md); the "
              "rig's owner cells and kmeans-grid's table are built once a model's calls reach 4096 points (about 0.3 s "
              "and 0.04 s), in the warm-up before these times. "
              "Maps interpolate only inside one camera's region and within 1/64 px of the exact map "
              "(docs/kernels.md, \"Maps\"). cv2.fisheye.projectPoints always allocates its 2N x 15 jacobian, so its "
              "own times are bimodal at 1e6 points and above: the ratio of medians and the ratio of the fastest "
              "repeats are both given. pycolmap OPENCV_FISHEYE's img_from_cam is the practical floor (no pose, no "
              "jacobian).", "",
              "Batches of panoramas (panok remap and panok sfm's per-panorama stages, in-process and on Dask: "
              "throughput, start-up, the driver's memory) are measured by `benchmarks/batch.py` in its own run: "
              "[BATCH.md](BATCH.md).", ""]
    for what, title, cols in (("project", "Projection (ns per point; ratio to cv2.fisheye.projectPoints at the same N)",
                               ["n", "name", "ns_per_point", "ratio_to_cv2_fisheye", "ratio_of_fastest"]),
                              ("unproject", "Unprojection (ns per point; ratio to cv2.fisheye.undistortPoints)",
                               ["n", "name", "ns_per_point", "ratio_to_cv2_fisheye"]),
                              ("map", "Maps (ns per output pixel; ratio to cv2.fisheye.initUndistortRectifyMap per pixel)",
                               ["n", "name", "ns_per_point", "ratio_to_cv2_fisheye"]),
                              ("calibrate", "Calibration (seconds)", ["n", "name", "seconds"]),
                              ("compile", "First calls in a new process: the kernels' compile cost (seconds)", ["name", "seconds"]),
                              ("memory", "Peak memory beyond the output, projectPoints of N points (bytes; tracemalloc)",
                               ["n", "name", "bytes_beyond_io", "bytes_io"])):
        sel = [r for r in rows if r["what"] == what]
        if not sel:
            continue
        lines += [f"## {title}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for r in sel:
            vals = [r.get(c, float("nan")) for c in cols]
            lines.append("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in vals) + " |")
        lines.append("")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small sizes and few repeats (a smoke run)")
    ap.add_argument("-o", "--output", default=str(HERE / "RESULTS.md"))
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    room = pk.datasets.ladybug2_room()
    models = {n: pk.calibrate(room.control.p_world, room.control.q, room.image_size, model=n)[0] for n in pk.model_names()}
    sizes = [1000, 10_000] if a.quick else [1000, 10_000, 100_000, 1_000_000, 10_000_000]
    rep = 3 if a.quick else 7
    rows = []
    for step, fn in (("projection", lambda: bench_projection(models, room, sizes, rep, rng)),
                     ("unprojection", lambda: bench_unprojection(models, room, sizes, rep, rng)),
                     ("maps", lambda: bench_maps(models, room, 3 if a.quick else 5)),
                     ("calibrate", lambda: bench_calibrate(3 if a.quick else 5, [10_000] if a.quick else [10_000, 100_000])),
                     ("memory", lambda: bench_memory(100_000 if a.quick else 10_000_000)),
                     ("compile", bench_compile)):
        print(f"benchmarks: {step} ...", file=sys.stderr, flush=True)
        gc.collect()
        time.sleep(SETTLE_S)
        rows += fn()
    info = machine()
    text = markdown(info, rows)
    Path(a.output).write_text(text)
    (Path(a.output).with_suffix(".json")).write_text(json.dumps({"machine": info, "rows": rows}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
