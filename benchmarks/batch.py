"""Batch remap and sfm preparation throughput, and the driver's memory -> benchmarks/BATCH.md.

Run: .venv/bin/python benchmarks/batch.py [--images N] [--sequence N]   (about 15 min on 2 cores)

Throughput: panoramas per second remapping N 2048x1024 panoramas (a Ladybug5+ model from its factory
file, the corrected equirectangular view, PNG) in-process (`--scheduler none`, the process's threads)
and on a LocalCluster of 1 and of 2 single-threaded workers once started (its start-up timed apart);
then whole runs of N and 2N panoramas, in-process and by the default, as a user waits for them. The
issue's targets: 2 single-threaded workers >= 1.6x one, the default no slower than in-process. Memory: the driver's peak Python allocations
(tracemalloc) remapping 250, 1000 and 3000 small panoramas on 2 workers: flat in the number of images.
SfM preparation: panoramas per second through panok sfm's per-panorama stages (rig views, masks, SIFT at
8192 features a panorama) of a rendered 2048x1024 sequence, in-process (COLMAP's extractor, one image a
core) and on LocalClusters of 1 and 2 workers once started (start-up apart).
"""
import argparse
import contextlib
import gc
import json
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np

import panok_cv as pk
from panok_cv.remap import remap_files

from rig_accuracy import processor

HERE = Path(__file__).resolve().parent


def panoramas(folder, n, size, seed=0):
    Path(folder).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8), (7, 7), 2.0)
    paths = []
    for k in range(n):
        paths.append(Path(folder) / f"pano_{k:04d}.png")
        assert cv2.imwrite(str(paths[-1]), np.roll(base, 17 * k, axis=1))
    return paths


def steady_throughput(model, paths, work, scheduler, workers):
    """Panoramas per second once running: for a cluster (the one `--scheduler local` starts:
    batch.connect), started once and warmed up (each worker has its maps) before the clock starts; the
    best of two runs. Returns (rate, the cluster's start-up seconds)."""
    from panok_cv.batch import connect
    start = 0.0
    with contextlib.ExitStack() as stack:
        if scheduler == "local":
            t0 = time.perf_counter()
            scheduler = stack.enter_context(connect("local", workers)).scheduler.address
            remap_files(model, paths[:2 * workers], Path(work) / f"warm{workers}", scheduler=scheduler,
                        progress=False)
            start = time.perf_counter() - t0
        best = np.inf
        for attempt in range(2):
            out = Path(work) / f"out_{workers}_{attempt}"
            t0 = time.perf_counter()
            result = remap_files(model, paths, out, scheduler=scheduler, progress=False)
            best = min(best, time.perf_counter() - t0)
            assert not result.failed and result.done == len(paths)
    return len(paths) / best, start


def end_to_end(model, paths, work, scheduler, workers=None):
    """Panoramas per second of one whole run as a user starts it (a local cluster started inside)."""
    t0 = time.perf_counter()
    result = remap_files(model, paths, Path(work) / f"e2e_{scheduler}_{len(paths)}", scheduler=scheduler,
                         workers=workers, progress=False)
    assert not result.failed and result.done == len(paths)
    return len(paths) / (time.perf_counter() - t0)


def sfm_preparation(n, work):
    """{execution: (panoramas per second, cluster start-up s)} of sfm's views + masks + SIFT stage."""
    from panok_adapters.colmap.sfm import DEFAULT_MAX_FEATURES, _prepare, _Stages
    from panok_cv import batch
    from panok_cv.datasets.sequence import TrueHead, render_sequence, write_sequence
    from panok_cv.views import build_views
    seq = render_sequence(seed=7, n_panoramas=n, image_size=(2048, 1024))
    folder = Path(work) / "sequence"
    write_sequence(seq, folder)
    names, paths = seq.names, [folder / name for name in seq.names]
    _, views = build_views(TrueHead(seq.room.head), "rig")
    out = {}
    for label, workers in (("in-process (--scheduler none)", None), ("LocalCluster, 1 single-threaded worker", 1),
                           ("LocalCluster, 2 single-threaded workers", 2)):
        with contextlib.ExitStack() as stack:
            t0 = time.perf_counter()
            client = None if workers is None else stack.enter_context(batch.connect("local", workers))
            if client is not None:
                _prepare(_empty(work, f"sfm-warm{workers}"), names[:workers], paths[:workers], views, DEFAULT_MAX_FEATURES,
                         _Stages(False), client)
            start = time.perf_counter() - t0
            t0 = time.perf_counter()
            _prepare(_empty(work, f"sfm-run{workers}"), names, paths, views, DEFAULT_MAX_FEATURES, _Stages(False), client)
            out[label] = (n / (time.perf_counter() - t0), start)
        print(f"sfm preparation, {label}: {out[label][0]:.3f} panoramas/s, start {start:.1f} s", file=sys.stderr,
              flush=True)
    return out


def _empty(work, name):
    folder = Path(work) / name
    folder.mkdir()
    return folder


def driver_peak_mb(model, n, work):
    """The driver's peak Python allocations (MB) remapping n small panoramas on a local cluster of 2
    workers (its scheduler runs in the driver's process), after a first run has imported everything."""
    paths = panoramas(Path(work) / f"small{n}", n, model.image_size)
    remap_files(model, paths[:20], Path(work) / f"small_warm{n}", scheduler="local", workers=2, progress=False)
    gc.collect()
    tracemalloc.start()
    remap_files(model, paths, Path(work) / f"small_out{n}", scheduler="local", workers=2, progress=False)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=64)
    ap.add_argument("--sequence", type=int, default=8)
    a = ap.parse_args()
    factory = pk.heads.factory_file("ladybug5p")
    big, small = pk.import_head(factory, (2048, 1024)), pk.import_head(factory, (128, 64))
    from panok_cv.batch import CLUSTER_FROM_CORES, CLUSTER_FROM_IMAGES
    with tempfile.TemporaryDirectory() as work:
        paths = panoramas(Path(work) / "big", a.images, big.image_size)
        steady = {}
        for label, scheduler, workers in (("in-process (--scheduler none)", "none", None),
                                          ("LocalCluster, 1 single-threaded worker", "local", 1),
                                          ("LocalCluster, 2 single-threaded workers", "local", 2)):
            steady[label] = steady_throughput(big, paths, work, scheduler, workers)
            print(f"{label}: {steady[label][0]:.2f} panoramas/s, start {steady[label][1]:.1f} s", file=sys.stderr,
                  flush=True)
        whole = {}
        for n in (a.images, 2 * a.images):
            batch = panoramas(Path(work) / f"e2e{n}", n, big.image_size)
            whole[n] = {"none": end_to_end(big, batch, work, "none"), "default": end_to_end(big, batch, work, None)}
            print(f"{n} images, whole run: {whole[n]}", file=sys.stderr, flush=True)
        memory = {n: driver_peak_mb(small, n, work) for n in (250, 1000, 3000)}
        sfm = sfm_preparation(a.sequence, work)
    none = steady["in-process (--scheduler none)"][0]
    one, two = steady["LocalCluster, 1 single-threaded worker"][0], steady["LocalCluster, 2 single-threaded workers"][0]
    lines = ["# Batch remap on Dask", "",
             f"One run of benchmarks/batch.py on {processor()}: panoramas 2048x1024 (PNG), a Ladybug5+ model from "
             "its factory file, the corrected equirectangular view.", "",
             f"Steady throughput ({a.images} panoramas; a cluster started and warmed up first, best of two runs):", "",
             "| execution | panoramas / s | cluster start-up (s) |", "|---|---|---|"]
    lines += [f"| {k} | {v:.2f} | {t:.1f} |" for k, (v, t) in steady.items()]
    lines += ["", "Whole runs as a user starts them (the default: in-process on fewer than "
              f"{CLUSTER_FROM_CORES} cores or below {CLUSTER_FROM_IMAGES} images, else a local cluster):", "",
              "| images | --scheduler none (panoramas / s) | default (panoramas / s) |", "|---|---|---|"]
    lines += [f"| {n} | {r['none']:.2f} | {r['default']:.2f} |" for n, r in whole.items()]
    worst = min(r["default"] / r["none"] for r in whole.values())
    lines += ["", "| target | measured | met |", "|---|---|---|",
              f"| 2 single-threaded workers >= 1.6x one | {two / one:.2f}x | {'yes' if two / one >= 1.6 else 'no'} |",
              f"| the default no slower than in-process | worst {worst:.2f}x | {'yes' if worst >= 0.95 else 'no'} |",
              f"| driver memory flat in the number of images (peak, 2 workers, 128x64 panoramas; met: 3000 images "
              f"within 10 % of 1000's) | {memory[250]:.2f} MB for 250, {memory[1000]:.2f} MB for 1000, "
              f"{memory[3000]:.2f} MB for 3000 | {'yes' if memory[3000] <= 1.1 * memory[1000] else 'no'} |", ""]
    lines += ["## panok sfm's per-panorama stages", "",
              f"Rig views, masks and SIFT (8192 features a panorama) of {a.sequence} rendered 2048x1024 panoramas "
              "of a Ladybug2 head; in-process COLMAP's extractor runs one image a core; a cluster started and warmed "
              "up first:", "", "| execution | panoramas / s | cluster start-up (s) |", "|---|---|---|"]
    lines += [f"| {k} | {v:.3f} | {t:.1f} |" for k, (v, t) in sfm.items()]
    lines.append("")
    (HERE / "BATCH.md").write_text("\n".join(lines))
    (HERE / "BATCH.json").write_text(json.dumps({"steady": steady, "whole_runs": whole, "driver_peak_mb": memory,
                                                 "sfm_preparation": sfm},
                                                indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
