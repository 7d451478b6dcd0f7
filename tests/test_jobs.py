"""``certgrid.fusion.jobs``: many maps in one run, built here or in worker processes and rendered
where they are built, with a progress callback; one map's failure is its outcome, not the run's."""

import contextlib
import functools

from conftest import CORRIDOR, SAMPLES

from certgrid import writers
from certgrid.fusion.build import build_log
from certgrid.fusion.jobs import Job, Outcome, run_jobs
from certgrid.fusion.options import BuildOptions
from certgrid.readers.base import InputError

RENDER = functools.partial(writers.render, formats=["npz", "json"], thresholds=writers.Thresholds(0.65, 0.25))


class Bar:
    """A progress bar as the jobs see one: opened with a label and a total, updated per chunk."""

    def __init__(self):
        self.opened, self.done = [], 0

    @contextlib.contextmanager
    def __call__(self, label, total):
        self.opened.append((label, total))
        yield self

    def update(self, n):
        self.done += n


def test_jobs_in_this_process_render_each_map_and_report_progress(tmp_path):
    jobs = [Job(str(CORRIDOR), f"{tmp_path}/{m}/corridor", m) for m in ("bayes", "fuzzy")]
    bar = Bar()
    outcomes = list(run_jobs(jobs, BuildOptions(), RENDER, progress=bar))
    assert [o.job for o in outcomes] == jobs and all(o.error is None for o in outcomes)
    assert bar.opened == [("corridor.csv", 5008)] * 2 and bar.done == 2 * 5008
    assert list(outcomes[1].files) == [f"{tmp_path}/fuzzy/corridor.npz", f"{tmp_path}/fuzzy/corridor.json"]
    assert outcomes[0].info["readings"] == build_log(str(CORRIDOR)).info["readings"]


def test_jobs_in_worker_processes_give_the_same_maps_and_failures_as_outcomes(tmp_path):
    jobs = [
        Job(str(CORRIDOR), f"{tmp_path}/a", "bayes"),
        Job(str(tmp_path / "missing.csv"), f"{tmp_path}/b", "bayes"),
        Job(str(SAMPLES / "corridor.mcap"), f"{tmp_path}/c", "dempster"),
    ]
    here = list(run_jobs(jobs, BuildOptions(), RENDER))
    apart = list(run_jobs(jobs, BuildOptions(jobs=2), RENDER))
    assert [o.job for o in apart] == jobs
    assert isinstance(apart[1].error, InputError) and str(apart[1].error) == str(here[1].error)
    assert apart[1] == Outcome(jobs[1], error=apart[1].error)  # no report, no files
    for a, b in zip(here, apart):
        assert a.files.keys() == b.files.keys()
        assert a.files.get(f"{tmp_path}/a.npz") == b.files.get(f"{tmp_path}/a.npz")


def test_a_map_out_of_memory_is_its_outcome(tmp_path, monkeypatch):
    from certgrid.fusion import prepare

    def no_memory(*args, **kwargs):
        raise MemoryError("Unable to allocate")

    monkeypatch.setattr(prepare, "build_map", no_memory)
    (outcome,) = run_jobs([Job(str(CORRIDOR), f"{tmp_path}/a", "bayes")], BuildOptions(), RENDER)
    assert isinstance(outcome.error, InputError) and outcome.files == {} and outcome.info == {}
    assert outcome.error.where == str(CORRIDOR) and "ran out of memory building the bayes map" in outcome.error.problem
    assert set(outcome.error.params) == {"resolution", "bounds", "max_cells"}  # said as options by the command
