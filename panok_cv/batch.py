"""Batches of independent per-image tasks, in-process or on Dask (docs/batch.md).

One task per image; what every task needs (the job: a model and its options) travels once per worker
(``Client.scatter(..., broadcast=True)``: each worker holds one copy and its tasks share it, so a job's
derived data, such as remap maps, is computed once a worker); only paths and short results travel per
task, the images are read and written by the workers. At most IN_FLIGHT_PER_WORKER tasks per worker are
submitted at a time, so the driver holds no pixels and, per image, only its names.

Where it runs (``scheduler``): ``none``, in this process; ``local``, a LocalCluster on this machine of
``workers`` single-threaded worker processes (default: one per core); an address (``tcp://host:8786``),
the cluster of that scheduler. Default (``None``): a local cluster for CLUSTER_FROM_IMAGES images or more
on a machine of CLUSTER_FROM_CORES cores or more, else in-process. In-process, the kernels and OpenCV's
remap already use every core and only the image codecs run on one, so on two cores it is the faster
(benchmarks/BATCH.md); with more cores the codecs' share grows and processes pay back their start-up
(seconds: they start, import the package and make their maps).

A task lost with its worker (a killed process, a lost machine) is run again elsewhere by Dask; the outputs
are written atomically (a file is whole or absent), so a run that completes has every output right. A
batch folder keeps a log of the images done (MANIFEST, one JSON line per image, with the job's key: a
hash of the model and the options): a rerun skips the images done under the same key and redoes the
others, so an interrupted run loses nothing and does nothing twice.
"""
import contextlib
import hashlib
import itertools
import json
import os
import uuid
from pathlib import Path

from tqdm.auto import tqdm

from .errors import InputError

CLUSTER_FROM_IMAGES = 200   # a local cluster's start-up (5-7 s here) paid back
CLUSTER_FROM_CORES = 4      # on 2 cores in-process and 2 workers are close (benchmarks/BATCH.md, docs/batch.md)
IN_FLIGHT_PER_WORKER = 4
MANIFEST = ".panok-batch.jsonl"
# Dask keeps its last messages and transitions for debugging (1000 by default, a few kB each): fewer, so
# that the driver's memory stops growing after the first hundred images, not the first thousand
DASK_LOG_LENGTH = 100
SYSTEM_MONITOR_SAMPLES = 240
# Dask remembers every task key it has split into its name (dask.utils.key_split, a cache of 100 000 keys,
# ~270 bytes each with the key): a local cluster's scheduler does it in this process, so the cache is
# emptied every KEY_CACHE_EVERY images (a pure cache: emptying it changes nothing but memory)
KEY_CACHE_EVERY = 256
# a local cluster's workers are one thread each (the kernels', OpenCV's and BLAS's): one image a core
SINGLE_THREADED = {"NUMBA_NUM_THREADS": "1", "OPENCV_FOR_THREADS_NUM": "1", "OMP_NUM_THREADS": "1"}
_NOTHING = object()


def job_key(*parts):
    """A short hash of a job's parts (the model's JSON text, the options): what makes two runs the same."""
    h = hashlib.sha256()
    for part in parts:
        h.update(json.dumps(part, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


class Manifest:
    """The log of a batch folder's completed images: ``done(name)`` if the log had ``name`` done under
    ``key`` when it was opened (what a run skips), ``record(name, outputs)`` appends one line (flushed: a
    killed driver keeps every line written; the names recorded are not held: a run's memory does not grow
    with its images)."""

    def __init__(self, folder, key):
        self.path, self.key = Path(folder) / MANIFEST, key
        self._done = set()
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    entry = json.loads(line)
                except ValueError:
                    continue            # a line cut short by a killed driver: that image is redone
                if entry.get("key") == key and all(Path(folder, o).exists() for o in entry.get("outputs", [])):
                    self._done.add(entry["image"])

    def done(self, name):
        return name in self._done

    def record(self, name, outputs):
        with open(self.path, "a") as f:
            f.write(json.dumps({"image": name, "key": self.key, "outputs": [Path(o).name for o in outputs]}) + "\n")
            f.flush()
            os.fsync(f.fileno())


def check_scheduler(scheduler, workers):
    """(scheduler, workers) checked: scheduler None, 'none', 'local' or an address; workers None or >= 1,
    and only for a local cluster (given alone, it asks for one)."""
    if scheduler not in (None, "none", "local") and ":" not in str(scheduler):
        raise InputError(f"--scheduler: expected none, local or a scheduler address such as tcp://host:8786, "
                         f"got {scheduler!r}")
    if workers is None:
        return scheduler, None
    if int(workers) < 1:
        raise InputError(f"--workers: expected at least 1, got {workers}")
    if scheduler not in (None, "local"):
        raise InputError(f"--workers is for --scheduler local (a cluster at an address has its own workers), "
                         f"not {scheduler}")
    return "local", int(workers)


def where(scheduler, n_tasks):
    """The scheduler a batch of n_tasks (None: not known) runs on: the given one, or by default a local
    cluster for a large batch on a machine of CLUSTER_FROM_CORES cores or more, else in-process."""
    if scheduler is not None:
        return scheduler
    large = n_tasks is None or n_tasks >= CLUSTER_FROM_IMAGES
    return "local" if large and (os.cpu_count() or 1) >= CLUSTER_FROM_CORES else "none"


def run(task, job, items, scheduler=None, workers=None, label="images", progress=True, client=None, total=None):
    """task(job, item) for every item; yields (item, result) as they complete (any order). ``items``: any
    iterable, read as the tasks are submitted (a generator of a survey's paths is never held whole);
    ``total``: how many it holds (len(items) when it has one), for the default scheduler and the progress
    bar (done / total, rate, time left; the same on every scheduler). ``client``: a Dask client from
    :func:`connect` to run on (several batches, one cluster); else the batch opens its own."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)
    items = iter(items)
    first = next(items, _NOTHING)
    if first is _NOTHING:
        return
    items = itertools.chain([first], items)
    scheduler = "dask" if client is not None else where(scheduler, total)
    bar = tqdm(total=total, unit=label, desc="panok", disable=not progress, leave=False)
    try:
        if scheduler == "none":
            for item in items:
                yield item, task(job, item)
                bar.update(1)
            return
        with contextlib.ExitStack() as stack:
            if client is None:
                client = stack.enter_context(connect(scheduler, workers))
            for item, result in _run_on(client, task, job, items):
                yield item, result
                bar.update(1)
    finally:
        bar.close()


@contextlib.contextmanager
def connect(scheduler, workers=None):
    """A Dask client of ``scheduler`` ('local': a LocalCluster of ``workers`` single-threaded worker
    processes, default one a core; else the address of a running scheduler), closed (and the local
    cluster with it) on leaving."""
    import dask
    import distributed
    with dask.config.set({"distributed.admin.low-level-log-length": DASK_LOG_LENGTH,
                          # the scheduler's samples of this machine's CPU, memory, disk and network for the
                          # dashboard (two a second, ~300 bytes each): the last two minutes, not hour
                          "distributed.admin.system-monitor.log-length": SYSTEM_MONITOR_SAMPLES,
                          # a local cluster's workers do not sample their stacks every 10 ms (the
                          # dashboard's profile page; a few per cent of a core each)
                          "distributed.worker.profile.enabled": False}):
        cluster = None
        if scheduler == "local":
            n = workers or (os.cpu_count() or 1)
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                               dashboard_address=":0", worker_dashboard_address=":0",
                                               silence_logs=40, env=SINGLE_THREADED,
                                               scheduler_kwargs={"extensions": _scheduler_extensions()})
            client = distributed.Client(cluster)
        else:
            client = distributed.Client(scheduler, timeout="20s")
        try:
            yield client
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def _scheduler_extensions():
    """A local cluster's scheduler extensions (it runs in this process): Dask's defaults, but spans that do
    not keep every submission's metadata. Dask's spans (the dashboard's per-span metrics) append each
    ``submit``'s collection metadata to the default span's list and never drop it: 300-400 bytes of the
    driver's memory an image, for good (distributed 2026.11; the dashboard does not show them per
    submission). Here each span keeps its groups, code and metrics, and the first submission's metadata."""
    from distributed.scheduler import DEFAULT_EXTENSIONS
    from distributed.spans import SpansSchedulerExtension

    class SpansWithoutHistory(SpansSchedulerExtension):
        def observe_tasks(self, tss, code, span_metadata):
            return super().observe_tasks(tss, code, {"collections": []} if self.spans else span_metadata)

    return {**DEFAULT_EXTENSIONS, "spans": SpansWithoutHistory}


def _run_on(client, task, job, items):
    from dask.utils import key_split
    from distributed import as_completed
    n_workers = max(1, len(client.scheduler_info(n_workers=-1)["workers"]))
    shared = client.scatter(job, broadcast=True, hash=False)
    pending = iter(items)
    running = as_completed()
    owner = {}
    # task keys (name, k): one string a batch. Dask's messages carry maps keyed by task keys, and msgpack
    # interns a map's string keys, which Python 3.12 then keeps for good (~130 bytes a task in the
    # scheduler's process: the driver's, for a local cluster); a tuple key's number is not interned
    name, number = f"{getattr(task, '__name__', 'task')}-{uuid.uuid4().hex}", itertools.count()

    def submit_next():
        item = next(pending, None)
        if item is not None:
            f = client.submit(task, shared, item, key=(name, next(number)), retries=2)
            owner[f.key] = item
            running.add(f)

    for _ in range(IN_FLIGHT_PER_WORKER * n_workers):
        submit_next()
    try:
        for done, f in enumerate(running, 1):
            item = owner.pop(f.key)
            result = f.result()
            f.release()
            submit_next()
            if done % KEY_CACHE_EVERY == 0:
                key_split.cache_clear()
            yield item, result
    finally:
        shared.release()
