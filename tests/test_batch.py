"""Batches on Dask (panok_cv/batch.py, panok remap --scheduler): the same files from every execution
mode, a worker killed mid-run, a corrupt image among good ones, and reruns that skip what is done. Real
LocalClusters (worker processes, loopback only)."""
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
from panok_cv.remap import remap_files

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
        written, failed, skipped = remap_files(model, images[:12], tmp_path / label, view="cube", size=(128, 128),
                                               seams=True, scheduler=scheduler, workers=workers, progress=False)
        assert not failed and not skipped and len(written) == 12 * 7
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
        written, failed, _ = remap_files(model, images, out, scheduler=cluster.scheduler_address, progress=False)
        watcher.join()
    assert killed and killed["at"] < len(images), "the worker was not killed mid-run"
    assert not failed and len(written) == len(images)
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
    for bad_args, why in ((["--scheduler", "nowhere"], "--scheduler"), (["--workers", "0"], "--workers")):
        assert main(["remap", str(model_file), *inputs[:2], "-o", str(tmp_path / "x"), *bad_args]) == 2
        assert why in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_a_rerun_skips_what_is_done_and_redoes_what_changed(model, images, tmp_path):
    out = tmp_path / "out"
    first, _, skipped = remap_files(model, images[:8], out, scheduler="none", progress=False)
    assert len(first) == 8 and not skipped
    stamps = {p: Path(p).stat().st_mtime_ns for p in first}
    written, _, skipped = remap_files(model, images[:8], out, scheduler="none", progress=False)
    assert not written and len(skipped) == 8
    assert all(Path(p).stat().st_mtime_ns == t for p, t in stamps.items())
    # an interrupted run: two images' outputs gone, the log's last line cut short
    lines = (out / MANIFEST).read_text().splitlines()
    (out / MANIFEST).write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:17])
    Path(first[0]).unlink()
    written, _, skipped = remap_files(model, images[:8], out, scheduler="none", progress=False)
    redone = {Path(p).name for p in written}
    assert Path(first[0]).name in redone and len(redone) == 2 and len(skipped) == 6
    # other options are other work: everything again
    written, _, skipped = remap_files(model, images[:8], out, yaw=30.0, scheduler="none", progress=False)
    assert len(written) == 8 and not skipped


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
    and those in flight (up to 100 000 otherwise, one an image). Each task's result comes back with its item."""
    import operator

    from dask.utils import key_split

    from panok_cv import batch
    monkeypatch.setattr(batch, "KEY_CACHE_EVERY", 64)
    with batch.connect("local", 1) as client:
        results = dict(batch._run_on(client, operator.add, 1000, range(300)))
        spans = client.cluster.scheduler.extensions["spans"].spans.values()
        kept = [len(s.metadata["collections"]) for s in spans if s.metadata is not None]
    assert results == {i: 1000 + i for i in range(300)}
    assert kept and max(kept) <= 1
    assert key_split.cache_info().currsize < 64 + 4 * batch.IN_FLIGHT_PER_WORKER
