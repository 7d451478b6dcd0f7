"""Many maps in one run: each of several logs with each of several calculi, built (in worker
processes, or one after the other here) and rendered where they are built; the caller writes
each map's files as its outcome arrives, in its own process.

    >>> from functools import partial
    >>> from certgrid import writers
    >>> jobs = [Job("sample_logs/corridor.csv", "maps/bayes/corridor", "bayes")]
    >>> render = partial(writers.render, formats=["png"], thresholds=writers.Thresholds(0.65, 0.25))
    >>> for outcome in run_jobs(jobs, BuildOptions(), render):
    ...     writers.write_outputs(outcome.files, overwrite=True)

This module draws nothing itself (``render`` is the caller's: the writers sit above the
fusion layer) and prints nothing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

from certgrid.readers.base import InputError

from .build import run_build
from .options import BuildOptions
from .parts import shared_dask_clients, worker_pool
from .prepare import prepare_build
from .types import MapResult

__all__ = ["Job", "Outcome", "run_job", "run_jobs"]

#: Renders a map: ``render(result, stem)`` -> the bytes of each output file, by path.
Render = Callable[[MapResult, str], dict]

#: ``progress(label, total)``: a context manager around one build whose value's ``update(n)`` is
#: called after each chunk of ``n`` of its ``total`` readings (``None``: not known), as a
#: ``click.progressbar`` or ``tqdm`` bar's is.
Progress = Callable[[str, "int | None"], contextlib.AbstractContextManager]


@dataclass(frozen=True)
class Job:
    """One map of a run: the log, the path stem of its outputs, the calculus (a key of ``METHODS``)."""

    log: str
    stem: str
    method: str


@dataclass(frozen=True)
class Outcome:
    """How one job went: the map's report (``MapResult.info``) and its rendered files (path ->
    bytes), or, if it failed, ``error``: the :class:`InputError` (bad input, or :func:`out_of_memory`)."""

    job: Job
    info: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    error: Exception | None = None


def run_job(job: Job, options: BuildOptions, render: Render, progress: Progress | None = None) -> Outcome:
    """Build and render one job's map with ``options`` (its ``method`` replaced by the job's).
    Bad input and running out of memory are the outcome's ``error``, not raised: one map's
    failure is not the others'."""
    try:
        prepared = prepare_build(job.log, dataclasses.replace(options, method=job.method))
        label = os.path.basename(prepared.log.path)
        with progress(label, prepared.reading_count) if progress else contextlib.nullcontext() as bar:
            result = run_build(prepared, progress=bar.update if bar else None)
        return Outcome(job, result.info, render(result, job.stem))
    except InputError as err:
        return Outcome(job, error=err)
    except MemoryError:
        return Outcome(job, error=out_of_memory(job))


def out_of_memory(job: Job) -> InputError:
    """The error of a job that ran out of memory: what to change."""
    problem = f"ran out of memory building the {job.method} map: use a coarser resolution or smaller bounds"
    return InputError(
        job.log,
        problem + " (a lower max_cells refuses such maps before any work)",
        params=("resolution", "bounds", "max_cells"),
    )


def run_jobs(
    jobs: Sequence[Job], options: BuildOptions, render: Render, *, progress: Progress | None = None
) -> Iterator[Outcome]:
    """Each job's :class:`Outcome`, in order, as each is done.

    Parameters
    ----------
    jobs : sequence of Job
        The maps to build.
    options : BuildOptions
        How to build them; with ``options.jobs > 1`` and more than one job (each built whole), the
        jobs are built in that many worker processes; parts of one log are built in parallel by
        the build itself (maps on a Dask cluster share one client per scheduler).
    render : callable
        ``render(result, stem)`` -> the files' bytes by path; picklable for worker processes
        (``functools.partial(certgrid.writers.render, formats=..., thresholds=...)``).
    progress : callable, optional
        As :data:`Progress`; used only for jobs built in this process.

    Close the iterator if it is not run to its end (``contextlib.closing``): worker processes
    still building are then stopped at once.
    """
    parallel = options.jobs > 1 and len(jobs) > 1 and not options.in_parts
    with shared_dask_clients(), worker_pool(options.jobs) if parallel else contextlib.nullcontext() as pool:
        if pool:
            yield from pool.map(run_job, jobs, [options] * len(jobs), [render] * len(jobs))
        else:
            yield from (run_job(job, options, render, progress) for job in jobs)
