"""One log built as time windows in parallel, then merged: the unit of distribution.

    log -> windows [t_k, t_k+1) -> one map per window (processes or a Dask cluster)
        -> merge_parts (in time order: bayes, borenstein and moravec composed exactly,
           the others by their map-combining rule) -> one map

Each worker opens the log itself (a local worker from the build's own reading of it, where
the reader can: ``Log.reopen``), so every worker must see the log's path (a shared filesystem
on a cluster); every part is built on the grid one build plans (:func:`part_seen`).  For
bayes (laser scans, clamped after each scan, included: a part keeps each cell's updates as one clamped add,
:func:`~certgrid.fusion.calculus.composable_parts`), dempster, fuzzy, borenstein and
moravec (its cuts on batch boundaries: :func:`~certgrid.fusion.moravec.part_windows`) the
merged map equals the one-process map to rounding, provided the pose-change
gate is off or no cut falls where it would skip a reading (a part does not
inherit the gate's last pose).

Also here: the pool of worker processes these builds (and a batch of logs)
run in, which leaves signals to the caller's process and stops at once when
the caller fails or is interrupted.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import dataclasses
import functools
import math
import os
import signal
import tempfile
import threading
import time

import numpy as np

from certgrid.readers.base import InputError, ParamName

from . import METHODS
from .calculus import composable_parts
from .mapfusion import merge_parts
from .moravec import owned_batches
from .options import BuildOptions
from .pipeline import NoReadings, log_seen_box, why_no_map
from .prepare import PreparedBuild, build_prepared, prepare_build, prepare_log
from .types import MapResult

__all__ = [
    "windows",
    "log_end",
    "part_map",
    "build_in_parts",
    "shared_dask_clients",
    "worker_pool",
    "keep_freed_memory",
]

#: Seconds to wait for a Dask scheduler to answer (Dask's own default is 30).
SCHEDULER_TIMEOUT = 10


def windows(parts: int, start: float | None, end: float | None, log_end: float) -> list[tuple]:
    """``parts`` consecutive [start, end) windows covering the requested window, in the seconds
    ``start``/``end`` count (from the log's start); a side not given ends at the log's start or
    at ``log_end``.  The outer ends stay open, so that no reading before or after is lost."""
    hi = log_end if end is None else end
    lo = min(0.0, hi) if start is None else start
    hi = max(lo, hi)  # a start past the log's end: every part but the last is empty
    cuts = [lo + (hi - lo) * k / parts for k in range(1, parts)]
    return list(zip([start] + cuts, cuts + [end]))


def log_end(log, options: BuildOptions) -> float:
    """Where ``log`` ends, in seconds from its start (as ``start``/``end`` count), from its pose
    track.  The reader cuts a log's own track to the start/end window, so it begins about
    ``start`` into the log; a ``poses_from`` track is whole, so it begins with the log."""
    if not len(log.poses):
        return 0.0
    p0, p1 = log.poses.span
    cut = options.start is not None and not options.poses_from
    return (max(options.start, 0.0) if cut else 0.0) + (p1 - p0)


def _one(options: BuildOptions, window: tuple) -> BuildOptions:
    return dataclasses.replace(options, start=window[0], end=window[1], parts=1, engine="local", scheduler=None)


def part_map(
    log_path: str, options: BuildOptions, window: tuple, owned=None, seen: tuple | None = None
) -> MapResult | NoReadings:
    """The map of one window, or the :class:`NoReadings` of a window that holds no usable
    reading (its counts still go into the merged report, its problem into the error);
    ``owned``: the batches a moravec part keeps (:func:`~certgrid.fusion.moravec.part_windows`);
    ``seen``: what the whole log saw (:func:`part_seen` of every part), for one build's grid."""
    keep_freed_memory()  # a Dask worker is not started by certgrid's command line
    try:
        with composable_parts(), owned_batches(owned):
            return build_prepared(_part_prepared(log_path, _one(options, window)), seen=seen)
    except NoReadings as empty:
        return empty


def part_seen(log_path: str, options: BuildOptions, window: tuple, owned=None) -> tuple | None:
    """What one window's readings saw (:func:`~certgrid.fusion.pipeline.seen_box`), None for a
    window without poses: the parts' boxes together are the whole log's, so every part is built
    on the grid one build plans (a ray through a cell corner crosses cells that depend on the
    grid's origin: parts on grids of their own would differ there)."""
    keep_freed_memory()
    prepared = _part_prepared(log_path, _one(options, window))
    where = prepared.config_path or "config"
    return log_seen_box(prepared.log, prepared.sensors, METHODS[options.method], prepared.given, where)


def _union(boxes: list) -> tuple | None:
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return None
    return (min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes), max(b[3] for b in boxes))


#: The build whose parts this process (or the workers it forks) makes: a part opens its window
#: from the log this build opened (``Log.reopen``: a CARMEN log's first pass is not read again).
_PARENT: PreparedBuild | None = None


#: The windows a process of this build has opened (``Log.reopen``), by window: the first
#: pass (:func:`part_seen`) opens a window, the second (:func:`part_map`) builds from it if the
#: same process builds that window, without opening it again; reset by each build.
_OPENED: dict = {}


def _part_prepared(log_path: str, one: BuildOptions) -> PreparedBuild:
    parent = _PARENT
    if parent is None or parent.log_path != log_path or parent.log.reopen is None or one.poses_from:
        return prepare_build(log_path, one)  # on a Dask worker, or a reader with no shortcut
    key = (one.start, one.end)
    if key in _OPENED:
        return _OPENED.pop(key)
    log = parent.log.reopen(one.read_options())
    _OPENED[key] = prepared = prepare_log(log, log_path, one, parent.config, parent.config_path, parent.given)
    return prepared


@contextlib.contextmanager
def _parent(prepared: PreparedBuild):
    global _PARENT
    _PARENT = prepared
    _OPENED.clear()
    try:
        yield
    finally:
        _PARENT = None
        _OPENED.clear()


def run(tasks: list[tuple], options: BuildOptions, work=None, pool=None) -> list:
    """``work`` (default ``part_map``) of every task, in order: on a Dask cluster, in processes
    (``pool``, a :func:`worker_pool`, else one of their own), or here."""
    work = work or part_map  # looked up when called: a test may wrap it
    if options.engine == "dask":
        with contextlib.ExitStack() as here:
            client = _dask_client(options, here)
            return client.gather([client.submit(work, *task, pure=False) for task in tasks])
    if pool is not None:
        return list(pool.map(work, *zip(*tasks)))
    if options.jobs > 1:
        with worker_pool(options.jobs) as pool:
            return list(pool.map(work, *zip(*tasks)))
    return [work(*task) for task in tasks]


def _local(options: BuildOptions) -> bool:
    """Whether a build's parts run in local worker processes (not on Dask, not here)."""
    return options.engine != "dask" and options.jobs > 1


def _local_pool(options: BuildOptions):
    """One :func:`worker_pool` for both passes of a build's parts (what they saw, their maps),
    where they run in local processes; else nothing."""
    return worker_pool(options.jobs) if _local(options) else contextlib.nullcontext(None)


#: The clients of a :func:`shared_dask_clients` block: (its exit stack, clients by key).
_SHARED: contextvars.ContextVar = contextvars.ContextVar("certgrid_dask_clients", default=None)


@contextlib.contextmanager
def shared_dask_clients():
    """Within this block every build on a Dask cluster with the same scheduler and jobs shares
    one client (and local cluster), closed when the block ends; outside one, each build
    connects and closes its own."""
    with contextlib.ExitStack() as stack:
        token = _SHARED.set((stack, {}))
        try:
            yield
        finally:
            _SHARED.reset(token)


def _dask_client(options: BuildOptions, here: contextlib.ExitStack):
    """The Dask client for ``options``: the shared one of a :func:`shared_dask_clients` block,
    else one closed with ``here``."""
    shared = _SHARED.get()
    if shared is None:
        return here.enter_context(_connect(options))
    stack, clients = shared
    key = (options.scheduler, options.jobs)
    if key not in clients:
        clients[key] = stack.enter_context(_connect(options))
    return clients[key]


@contextlib.contextmanager
def _connect(options: BuildOptions):
    """A client of ``options.scheduler``, or of a local cluster of ``options.jobs`` worker
    processes; on leaving, the client and any cluster made here are closed (quietly: the
    cluster keeps Dask's log at warnings until it is closed)."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise InputError(ParamName("engine='dask'"), "needs Dask: pip install 'certgrid[dask]'") from None
    if options.scheduler:
        try:
            client = Client(options.scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, ValueError, TypeError) as err:  # unreachable, or not an address
            raise InputError(options.scheduler, f"cannot connect to the Dask scheduler ({err})") from None
        with client:
            yield client
        return
    # no dashboard, and the scheduler's HTTP server on a free local port, not on 8787
    with (
        LocalCluster(
            n_workers=max(1, options.jobs),
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def build_in_parts(prepared: PreparedBuild) -> MapResult:
    """The map of a prepared build made as ``options.parts`` windows (``2 * jobs`` on a Dask
    cluster when ``parts`` is 1) and merged by the calculus's rule.  Its ``info`` holds the
    parts' merged counts and the engine's windows."""
    t0 = time.perf_counter()
    o, log = prepared.options, prepared.log
    calculus = METHODS[o.method]
    if calculus.combining is None and not hasattr(calculus, "compose"):
        raise InputError(prepared.log_path, f"{o.method} maps cannot be built in parts: {calculus.no_combining}")
    parts = o.parts if o.parts > 1 else 2 * max(1, o.jobs)
    spans = windows(parts, o.start, o.end, log_end(log, o))  # with a poses_from track: its span
    plan = getattr(calculus, "part_windows", None)  # moravec: cuts on batch boundaries
    reads = plan(prepared, spans) if plan else [(w, None) for w in spans]
    spans = [w for w, _ in reads]
    tasks = [(prepared.log_path, o, w, owned) for w, owned in reads]
    # the folder the maps come back through outlives the workers (they are stopped first), which fork after
    with _parent(prepared), _shipping(o) as work, _local_pool(o) as pool:
        seen = None if (o.bounds or prepared.config.bounds) else _union(run(tasks, o, part_seen, pool))
        results = [_received(r) for r in run([(*task, seen) for task in tasks], o, work, pool)]
    complete = getattr(calculus, "parts_complete", None)
    if complete is not None and not complete(results, reads):  # moravec: a part missed batches
        return _in_one_part(prepared, time.perf_counter() - t0)
    maps = [r for r in results if isinstance(r, MapResult)]
    counted = [r.info["readings"] if isinstance(r, MapResult) else r.readings for r in results]
    if not maps:
        raise _no_map(log, results)
    params = maps[0].info["parameters"]
    result = merge_parts(calculus, maps, _calculus_params(params), [prepared.log_path] * len(maps))
    result.info.update(_merged_info(maps, counted, params, time.perf_counter() - t0))
    result.info["engine"] = {
        "name": o.engine,
        "parts": len(spans),
        "parts_with_readings": len(maps),
        "scheduler": o.scheduler,
        "windows": [[None if t is None else round(t, 6) for t in w] for w in spans],  # s, to the microsecond
    }
    return result


#: A part's array of at least this many bytes goes from a local worker to the parent as a file.
SHIP_BYTES = 1 << 16


def _calculus_params(reported: dict) -> dict:
    """The parameters a merge reads (``prior``, ``safe_set``: the calculus's, one set): the report's,
    or where they differ by sensor (a dict by sensor name) its first sensor's, as one build combines
    its sensor groups with the first's."""
    first = next(iter(reported.values()), None)
    return first if isinstance(first, dict) else reported


@contextlib.contextmanager
def _shipping(options: BuildOptions):
    """The work of a part's map: :func:`part_map`, or where the parts run in a local pool
    (:func:`_local_pool`) :func:`_shipped` into a folder of its own, removed on leaving (enter this
    before the pool, so that its workers are stopped first).  Pickled through the pool's pipe, the
    two maps of a 5 cm building (four float64 layers each) took 0.16-0.4 s to reach the parent;
    written and read as files (in the page cache), 0.02 s a part."""
    if not _local(options):
        yield part_map
        return
    with tempfile.TemporaryDirectory(prefix="certgrid-parts-", ignore_cleanup_errors=True) as folder:
        yield functools.partial(_shipped, folder)


class _Shipped:
    """An array left in a file by a worker (:func:`_shipped`), read once by the parent."""

    def __init__(self, array: np.ndarray, folder: str):
        fd, self.path = tempfile.mkstemp(".npy", dir=folder)
        with os.fdopen(fd, "wb") as f:
            np.save(f, array, allow_pickle=False)

    def read(self) -> np.ndarray:
        array = np.load(self.path, allow_pickle=False)
        os.unlink(self.path)
        return array


def _shipped(folder: str, *task) -> MapResult | NoReadings:
    """:func:`part_map` of ``task``, its large arrays left in ``folder`` (:func:`_received`)."""
    ship = lambda a: _Shipped(a, folder) if isinstance(a, np.ndarray) and a.nbytes >= SHIP_BYTES else a  # noqa: E731
    return _each_array(part_map(*task), ship)


def _received(result):
    """A part's map from :func:`_shipped` with its arrays read back (anything else as it is)."""
    return _each_array(result, lambda a: a.read() if isinstance(a, _Shipped) else a)


def _each_array(result, change):
    """``result`` (a MapResult: its groups' and snapshots' too) with ``change`` applied to its arrays."""
    if not isinstance(result, MapResult):
        return result
    return dataclasses.replace(
        result,
        occupancy=change(result.occupancy),
        observed=change(result.observed),
        layers={k: change(v) for k, v in result.layers.items()},
        groups={k: _each_array(g, change) for k, g in result.groups.items()},
        snapshots=[(t, _each_array(m, change)) for t, m in result.snapshots],
    )


def _in_one_part(prepared: PreparedBuild, wall: float) -> MapResult:
    """The build in one process, after parts that could not be merged exactly (``wall``: their
    seconds); its ``engine`` says so."""
    o = prepared.options
    result = build_prepared(prepared)
    result.info["engine"] = {
        "name": "local",
        "parts": 1,
        "parts_with_readings": 1,
        "scheduler": None,
        "windows": [[o.start, o.end]],
        "parts_discarded_s": wall,
    }
    return result


def _merged_info(maps: list, counted: list[dict], params: dict, wall: float) -> dict:
    """The merged report of the parts' maps; ``counted`` holds every part's reading counts,
    the parts without a map included."""
    add = lambda key: sum(m.info.get(key) or 0 for m in maps)  # noqa: E731
    return {
        "parameters": params,
        "readings": _summed(counted),
        "cell_updates": add("cell_updates"),
        "footprint_cells": add("footprint_cells"),
        "order_dependent": maps[0].info["order_dependent"],
        "fusion": "reading",
        "robot_footprint": _footprints([m.info.get("robot_footprint") for m in maps]),
        "beyond_max_range": _beyond([m.info.get("beyond_max_range") or {} for m in maps]),
        "groups": None,
        "grid_bytes": max(m.info.get("grid_bytes") or 0 for m in maps),
        "bytes_per_cell": maps[0].info.get("bytes_per_cell"),
        "timings": {"build_s": wall, "parts_integrate_s": math.fsum(m.info["timings"]["integrate_s"] for m in maps)},
    }


def _beyond(parts: list[dict]) -> dict:
    """The parts' no-returns that spread over many ranges (the report's ``beyond_max_range``), by
    sensor: their readings summed, the span of all."""
    out: dict = {}
    for part in parts:
        for name, b in part.items():
            if name not in out:
                out[name] = dict(b)
                continue
            o = out[name]
            o.update(readings=o["readings"] + b["readings"], of=o["of"] + b["of"], from_m=min(o["from_m"], b["from_m"]))
            o["to_m"] = max(o["to_m"], b["to_m"])
    return out


def _footprints(parts: list[dict | None]) -> dict | None:
    """The robot footprint of the parts' reports: its outline, the poses and cells of all parts."""
    if parts[0] is None:
        return None
    return {**parts[0], "poses": sum(p["poses"] for p in parts), "cells": sum(p["cells"] for p in parts)}


def _summed(counted: list[dict]) -> dict:
    """The reading counts (total, used, discarded by reason) of all parts together."""
    readings = {"total": 0, "used": 0, "discarded": {}}
    for r in counted:
        readings["total"] += r["total"]
        readings["used"] += r["used"]
        for why, n in r["discarded"].items():
            readings["discarded"][why] = readings["discarded"].get(why, 0) + n
    return readings


def _no_map(log, empties: list[NoReadings]) -> NoReadings:
    """The error one build of the whole window gives when no part gave a map: ``build_map``'s
    reasons (``why_no_map``) for the parts' counts together (``log`` is the whole window's)."""
    readings = _summed([e.readings for e in empties])
    span = (min(e.span[0] for e in empties), max(e.span[1] for e in empties))
    return NoReadings(log.path, why_no_map(readings, span, log.poses, log.skipped), readings, span)


# ----------------------------------------------------------------------------
# Worker processes

#: mallopt parameters (glibc's malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_memory() -> bool:
    """Let glibc's malloc reuse freed memory for numpy's temporaries instead of mapping fresh pages.

    By default glibc gives blocks over 128 kB (raised on the fly, up to 32 MB) to ``mmap`` and
    trims freed heap beyond twice that, so the 0.25-8 MB temporaries of a build keep coming
    back as new pages, each one faulted and zeroed again: a third of a sonar build went there.
    Blocks up to 32 MB now come from the heap and up to 64 MB of freed heap is kept for reuse
    (peak memory unchanged: it is the freed memory that stays).  Elsewhere than glibc there is
    no ``mallopt`` and nothing to do.  Returns True if set.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this interpreter runs on
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, 32 << 20)) and bool(mallopt(_M_TRIM_THRESHOLD, 64 << 20))


def _worker_signals() -> None:
    """A worker leaves signals to the caller's process: Ctrl-C (sent to the whole process
    group) is ignored here, and SIGTERM (to the group, from a batch system) ends it at once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextlib.contextmanager
def _signals_held(signums: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)):
    """Signals that arrive within the block reach their handlers when it ends.

    Python drops an exception raised in an at-fork hook, and a handler can run in one: a
    Ctrl-C while workers are forked would be lost.  Only the main thread sets handlers; a
    handler installed outside Python (``None``) is left alone.
    """
    old = {s: signal.getsignal(s) for s in signums}
    if threading.current_thread() is not threading.main_thread() or None in old.values():
        yield
        return
    caught: list[int] = []
    for s in signums:
        signal.signal(s, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(caught):
            signal.raise_signal(s)


@contextlib.contextmanager
def worker_pool(jobs: int):
    """A pool of ``jobs`` worker processes.  If the body fails or is interrupted (SIGINT,
    SIGTERM), pending work is cancelled and the workers are stopped at once, not waited for;
    a worker the system killed (out of memory, most often) is an InputError, not a traceback.
    The workers start here, with signals held while they are forked (none is lost)."""
    from concurrent.futures import ProcessPoolExecutor  # here: a build in one process never loads it
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_worker_signals)
    try:
        with _signals_held():
            pool.submit(int)  # the first task starts the workers (forks them all, with "fork")
        yield pool
    except BaseException as err:
        _stop_pool(pool)
        if isinstance(err, BrokenProcessPool):
            raise InputError(
                ParamName("jobs"),
                "a worker process was killed (by the system: out of memory?); "
                "the maps it and the others were building were not written",
            ) from None
        raise
    pool.shutdown(wait=True)


#: Seconds to wait for a stopped pool's workers and manager thread before giving up on them.
STOP_TIMEOUT = 5


def _stop_pool(pool) -> None:
    """Cancel ``pool``'s pending work and kill its workers, leaving no thread that blocks exit.

    A worker killed while it sends a result back leaves the executor's manager thread
    waiting in ``recv`` for the rest of the message, and the interpreter joins that thread
    at exit: the caller would hang.  This process holds the result pipe's last write end once
    the workers are dead, so closing it ends that ``recv`` (the manager then sees a broken
    pool and exits).  The attributes are CPython's ``ProcessPoolExecutor`` internals (3.9+).
    """
    workers = list((getattr(pool, "_processes", None) or {}).values())
    results = getattr(pool, "_result_queue", None)
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for worker in workers:
        worker.kill()  # SIGKILL: at once, even a worker stopped by SIGSTOP
    for worker in workers:
        worker.join(STOP_TIMEOUT)
    writer = getattr(results, "_writer", None)
    if writer is not None:
        writer.close()
    if manager is not None:
        manager.join(STOP_TIMEOUT)
