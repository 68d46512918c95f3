"""Batches on Dask (panok_cv/batch.py, panok remap --scheduler): the same files from every execution
mode, a worker killed mid-run, a corrupt image among good ones, and reruns that skip what is done. Real
LocalClusters (worker processes, loopback only)."""
import json
import os
import signal
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import panok_cv as pk
from panok_cv.batch import MANIFEST, check_scheduler
from panok_cv.cli import main
from panok_cv.model_io import save_model
from panok_cv import remap
from panok_cv.remap import RemapSummary, remap_files, repeated_names

SIZE = (512, 256)


@pytest.fixture(scope="module")
def model():
    return pk.import_head(pk.heads.factory_file("ladybug5p"), SIZE)


@pytest.fixture(scope="module")
def images(tmp_path_factory, model):
    folder = tmp_path_factory.mktemp("panoramas")
    rng = np.random.default_rng(5)
    paths = []
    for k in range(40):
        img = cv2.GaussianBlur(rng.integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8), (5, 5), 1.5)
        paths.append(folder / f"pano_{k:02d}.png")
        cv2.imwrite(str(paths[-1]), img)
    return paths


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(Path(folder).iterdir()) if p.name != MANIFEST}


def test_every_execution_mode_writes_the_same_files(model, images, tmp_path):
    out = {}
    for label, scheduler, workers in (("none", "none", None), ("one", "local", 1), ("two", "local", 2)):
        result = remap_files(model, images[:12], tmp_path / label, view="cube", size=(128, 128), seams=True,
                             scheduler=scheduler, workers=workers, progress=False)
        assert result == RemapSummary(done=12, written=12 * 7, skipped=0, failed=[])
        out[label] = _files(tmp_path / label)
    assert len(out["none"]) == 12 * 7
    assert out["none"] == out["one"] == out["two"]


def test_a_worker_killed_mid_run_loses_nothing(model, images, tmp_path):
    from distributed import Client, LocalCluster
    reference = tmp_path / "reference"
    remap_files(model, images, reference, scheduler="none", progress=False)
    out = tmp_path / "out"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=40) as cluster:
        with Client(cluster) as client:        # closed before the run's own client starts (one loop at a time)
            pids = list(client.run(os.getpid).values())
        killed = {}

        def kill_one_when_started():
            while not killed and time.monotonic() < deadline:
                done = len(list(out.glob("pano_*.png"))) if out.exists() else 0
                if done >= 4:
                    os.kill(pids[0], signal.SIGKILL)
                    killed["at"] = done
                time.sleep(0.005)

        deadline = time.monotonic() + 120
        watcher = threading.Thread(target=kill_one_when_started)
        watcher.start()
        result = remap_files(model, images, out, scheduler=cluster.scheduler_address, progress=False)
        watcher.join()
    assert killed and killed["at"] < len(images), "the worker was not killed mid-run"
    assert not result.failed and result.done == len(images)
    assert _files(out) == _files(reference)


def test_a_corrupt_image_is_named_the_others_written_exit_2(model, images, tmp_path, capsys):
    bad = tmp_path / "pano_bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"not an image" * 50)
    model_file = tmp_path / "model.json"
    save_model(model, model_file)
    inputs = [str(p) for p in images[:3]] + [str(bad)] + [str(p) for p in images[3:6]]
    code = main(["remap", str(model_file), *inputs, "-o", str(tmp_path / "out"), "--scheduler", "local",
                 "--workers", "2"])
    err = capsys.readouterr().err
    assert code == 2 and "pano_bad.png" in err and "cannot be read" in err
    assert sorted(_files(tmp_path / "out")) == sorted(Path(p).name for p in inputs if "bad" not in p)
    for bad_args, why in ((["--scheduler", "nowhere"], "--scheduler"), (["--workers", "0"], "--workers"),
                          (["--depth", "-1"], "depth"), (["--depth", "nan"], "depth")):
        assert main(["remap", str(model_file), *inputs[:2], "-o", str(tmp_path / "x"), *bad_args]) == 2
        assert why in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_a_rerun_skips_what_is_done_and_redoes_what_changed(model, images, tmp_path):
    out = tmp_path / "out"
    first = remap_files(model, images[:8], out, scheduler="none", progress=False)
    assert (first.done, first.skipped) == (8, 0)
    stamps = {p.name: p.stat().st_ino for p in out.glob("pano_*.png")}
    assert len(stamps) == 8
    again = remap_files(model, images[:8], out, scheduler="none", progress=False)
    assert (again.done, again.skipped) == (0, 8)
    assert {p.name: p.stat().st_ino for p in out.glob("pano_*.png")} == stamps
    # an interrupted run: one image's output gone, the log's last line cut short, a worker's temporary
    # file left beside a whole output
    lines = (out / MANIFEST).read_text().splitlines()
    (out / MANIFEST).write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:17])
    (out / "pano_00.png").unlink()
    (out / ".pano_03.png.k2x9a1zq.tmp").write_bytes(b"half an imag")
    redo = remap_files(model, images[:8], out, scheduler="none", progress=False)
    assert (redo.done, redo.skipped) == (2, 6)
    cut = json.loads(lines[-1])["image"]
    rewritten = {n for n, t in stamps.items() if n != "pano_00.png" and (out / n).stat().st_ino != t}
    assert rewritten == {cut} and (out / "pano_00.png").is_file()
    assert not list(out.glob(".*.tmp"))
    # other options are other work: everything again
    other = remap_files(model, images[:8], out, yaw=30.0, scheduler="none", progress=False)
    assert (other.done, other.skipped) == (8, 0)


def test_scheduler_arguments_are_checked():
    assert check_scheduler(None, None) == (None, None)
    assert check_scheduler("tcp://10.0.0.5:8786", None) == ("tcp://10.0.0.5:8786", None)
    assert check_scheduler(None, "3") == ("local", 3)
    for bad in (("somewhere", None), ("local", 0), ("none", 2), ("tcp://10.0.0.5:8786", 2)):
        with pytest.raises(pk.InputError):
            check_scheduler(*bad)


def test_a_local_clusters_scheduler_keeps_nothing_per_image(monkeypatch):
    """The driver's memory stays flat in the number of images: after 300 tasks on a local cluster (its
    scheduler in this process) no span keeps more than one submission's metadata (Dask's default span keeps
    one an image, for good) and Dask's cache of split task keys holds no more than KEY_CACHE_EVERY keys
    and those in flight (up to 100 000 otherwise, one an image). The task keys share one string (msgpack
    interns the string keys of the maps Dask's messages carry, for good on Python 3.12: a string a task
    would stay). Each task's result comes back with its item."""
    import operator

    from dask.utils import key_split

    from panok_cv import batch
    monkeypatch.setattr(batch, "KEY_CACHE_EVERY", 64)
    with batch.connect("local", 1) as client:
        keys, submit = [], client.submit
        monkeypatch.setattr(client, "submit", lambda *a, **k: keys.append(k["key"]) or submit(*a, **k))
        results = dict(batch._run_on(client, operator.add, 1000, range(300)))
        spans = client.cluster.scheduler.extensions["spans"].spans.values()
        kept = [len(s.metadata["collections"]) for s in spans if s.metadata is not None]
    assert results == {i: 1000 + i for i in range(300)}
    assert kept and max(kept) <= 1
    assert key_split.cache_info().currsize < 64 + 4 * batch.IN_FLIGHT_PER_WORKER
    assert len(keys) == 300 and len({name for name, _ in keys}) == 1 and len(set(keys)) == 300


def test_repeated_input_names_are_refused_before_anything_is_written(model, images, tmp_path, monkeypatch):
    twin = tmp_path / "elsewhere" / images[3].name
    twin.parent.mkdir()
    twin.write_bytes(images[3].read_bytes())
    with pytest.raises(pk.InputError, match="pano_03.png repeats"):
        remap_files(model, [*images[:5], twin], tmp_path / "out", scheduler="none", progress=False)
    assert not (tmp_path / "out").exists()
    paths = [*images[:6], twin, images[5]]
    assert repeated_names(paths) == ["pano_03.png", "pano_05.png"]
    assert repeated_names(images) == []
    # the names are held as hashes: names whose hashes collide are told apart by the names themselves
    monkeypatch.setattr(remap, "hash", lambda name: 7, raising=False)
    assert repeated_names(paths) == ["pano_03.png", "pano_05.png"] and repeated_names(images) == []
