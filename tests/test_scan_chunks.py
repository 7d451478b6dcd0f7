"""A chunk never ends inside a scan: the beams of a laser scan (or a cloud's points) share its time
stamp and reach a calculus together, whatever the chunk size, so each cell is updated once per scan.
A scan cut in two at a chunk boundary was two scans: the map depended on where the cut fell."""

import math

import numpy as np
import ros_recording as rr
from conftest import write
from hypothesis import given, settings
from hypothesis import strategies as st
from test_readers_carmen import flaser_line

from certgrid.fusion import METHODS
from certgrid.fusion.pipeline import GateSpec, GridSpec, build_map, resolve_sensors
from certgrid.readers import ReadOptions, open_log
from certgrid.readers.base import Readings, Sensor, scan_cuts, sorted_chunks


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(1, 9), max_size=60), st.integers(1, 20))
def test_scan_cuts_end_chunks_between_time_stamps(groups, size):
    time = np.repeat(np.arange(len(groups), dtype=np.float64), groups)
    cuts = scan_cuts(time, size)
    assert cuts[0] == 0 and cuts[-1] == len(time)
    assert all(a < b for a, b in zip(cuts, cuts[1:]))
    for b in cuts[1:-1]:
        assert time[b - 1] != time[b]  # a chunk ends where the stamp changes
    # each cut is the end of the stamp holding a multiple of chunk_size: chunks of about that size
    ends = {int(np.flatnonzero(time == time[m - 1])[-1]) + 1 for m in range(size, len(time), size)}
    assert set(cuts[1:-1]) == ends - {len(time)}


def stamps_per_chunk(log):
    return [set(c.time.tolist()) for c in log.chunks()]


def assert_no_stamp_in_two_chunks(log):
    seen: set = set()
    for stamps in stamps_per_chunk(log):
        assert not stamps & seen
        seen |= stamps


def test_sorted_chunks_keep_scans_whole():
    t = np.array([3.0, 3.0, 3.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0])  # a clock that jumped back
    chunks = [Readings.of(t[:5], np.zeros(5), np.ones(5)), Readings.of(t[5:], np.zeros(4), np.ones(4))]
    got = [c.time.tolist() for c in sorted_chunks(lambda: iter(chunks), 3)]
    assert got == [[1.0, 1.0, 2.0, 2.0, 2.0, 2.0], [3.0, 3.0, 3.0]]


def test_sorted_chunks_hold_only_what_a_jump_can_reach():
    """A long log whose clock jumps back 0.5 s now and then: the readings come out in the order a stable
    sort of the whole log gives, in whole scans, while at most a few chunks' worth is held at a time."""
    rng = np.random.default_rng(3)
    scans = np.arange(4000) * 0.1
    scans[rng.choice(4000, 40, replace=False)] -= 0.5  # clock jumps back
    time = np.repeat(scans, 5)  # five beams a scan
    whole = Readings.of(time, np.zeros(len(time)), np.arange(len(time)) % 7 + 1.0, z=np.arange(len(time)) * 1.0)
    chunks = [whole.take(slice(a, a + 50)) for a in range(0, len(time), 50)]
    read = [0]

    def file_order():
        read[0] = 0
        for c in chunks:
            read[0] += len(c)
            yield c

    got, held = [], []
    for c in sorted_chunks(file_order, 100):
        got.append(c)
        held.append(read[0] - sum(map(len, got)))  # read in the second pass, not yet passed on
    order = np.argsort(time, kind="stable")
    np.testing.assert_array_equal(np.concatenate([c.time for c in got]), time[order])
    np.testing.assert_array_equal(np.concatenate([c.z for c in got]), whole.z[order])
    assert all(c.time[-1] != d.time[0] for c, d in zip(got, got[1:]))  # no scan in two chunks
    assert max(map(len, got)) < 200 and max(held) < 300  # of 20,000 readings


LASER = Sensor("l", kind="laser", x=0.0, y=0.0, yaw=0.0, max_range=4.0)


def laser_csv(path, scans=12, beams=9):
    """A robot driving along x, a 9-beam laser over 90 degrees, one row per beam (a scan's rows share
    its time), a wall 3 m ahead; beam 4 of every third scan has no return."""
    rows = ["time,x,y,yaw,sensor,range,bearing"]
    for k in range(scans):
        t = 0.1 * k
        rows.append(f"{t:.1f},{0.2 * k:.2f},0.05,0.0,,,")
        for b in range(beams):
            bearing = -math.pi / 4 + b * math.pi / 2 / (beams - 1)
            r = "inf" if (b == 4 and k % 3 == 0) else f"{(3.0 - 0.2 * k) / math.cos(bearing):.4f}"
            rows.append(f"{t:.1f},,,,l,{r},{bearing:.6f}")
    return write(path, "\n".join(rows) + "\n")


def maps_by_chunk_size(path, sizes, method, sensor=LASER):
    out = []
    for size in sizes:
        log = open_log(str(path), ReadOptions(chunk_size=size))
        assert_no_stamp_in_two_chunks(log)
        sensors = resolve_sensors(log.sensors, [sensor], str(path))
        r = build_map(log, sensors, METHODS[method], {}, grid=GridSpec(0.1, (-0.5, -2.0, 4.0, 2.0)), gate=GateSpec())
        out.append(r)
    return out


def test_csv_laser_map_does_not_depend_on_the_chunk_size(tmp_path):
    path = laser_csv(tmp_path / "l.csv")
    for method in ("bayes", "dempster"):
        whole, *cut = maps_by_chunk_size(path, [10**6, 4, 7, 13], method)
        for r in cut:
            assert r.info["cell_updates"] == whole.info["cell_updates"]
            np.testing.assert_array_equal(r.occupancy, whole.occupancy)


def test_carmen_laser_sorted_after_a_jump_keeps_scans_whole(tmp_path):
    """The CARMEN reader re-sorts a log whose clock jumped back (sorted_chunks): its chunks too
    end between scans, and the map is the one of the log written in order."""
    times = [1.0, 2.0, 3.0, 2.5, 4.0, 5.0]  # 2.5 jumps back
    ranges = [[2.0 + 0.01 * b + 0.1 * k for b in range(180)] for k in range(len(times))]
    poses = [(1.0 + 0.1 * k, 2.0, 0.0) for k in range(len(times))]
    jumped = rr.write_carmen(
        tmp_path / "j.log", lines=[flaser_line(t, r, pose=p) for t, r, p in zip(times, ranges, poses)]
    )
    order = np.argsort(times, kind="stable")
    in_order = rr.write_carmen(
        tmp_path / "o.log", lines=[flaser_line(times[i], ranges[i], pose=poses[i]) for i in order]
    )
    flaser = Sensor("flaser", kind="laser", max_range=8.0)
    got = maps_by_chunk_size(jumped, [100, 250], "dempster", flaser) + maps_by_chunk_size(
        in_order, [10**6], "dempster", flaser
    )
    for r in got[:2]:
        assert r.info["cell_updates"] == got[2].info["cell_updates"]
        np.testing.assert_array_equal(r.layers["m_empty"], got[2].layers["m_empty"])


def test_mcap_chunks_keep_scans_whole(tmp_path):
    for size in (1, 3, 7):
        assert_no_stamp_in_two_chunks(open_log(str(rr.write_mcap(tmp_path / "run.mcap")), ReadOptions(chunk_size=size)))
