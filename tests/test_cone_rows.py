"""The compiled placement of cone readings gives numpy's values, bit for bit.

``kernel.cone_rows`` (the readings of a group in heading-class order), ``kernel.cone_needs`` (each row's
template cells) and ``kernel.wrap_angle`` (the beam headings of ``_place``) against the numpy path they stand
in for, on random readings, wrapped headings, headings on a class's edge, tied reaches and edge values.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from certgrid.fusion import geometry, kernel
from certgrid.fusion.geometry import Frame, Grid, cone_classes
from certgrid.fusion.pipeline import GateSpec, _Gate, cos_sin
from certgrid.readers.base import wrap_angle

needs_compiled = pytest.mark.skipif(not kernel.available(), reason="the compiled kernel is not built here")


@pytest.fixture(autouse=True)
def compiled_kernel():
    """The compiled kernel on (where built), whatever ``CERTGRID_NUMPY`` says: its values are what is tested."""
    with kernel.numpy_only(not kernel.available()):
        yield


FIELDS = ("reading", "base", "px", "py", "within", "offset", "ox", "oy", "need")


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal dtypes and bytes (so -0.0 is not 0.0, and a NaN is the same NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a.view(np.uint8), b.view(np.uint8))


def readings(seed: int, n: int):
    """Random sonar readings around a 27 m x 6 m grid: any heading (some 2 pi off, some on a class's edge)."""
    rng = np.random.default_rng(seed)
    sx, sy = rng.uniform(-2.0, 30.0, n), rng.uniform(-1.0, 8.0, n)
    yaw = rng.uniform(-math.pi, math.pi, n) + 2 * math.pi * rng.integers(-3, 4, n)
    width = 2 * math.pi / geometry.HEADING_CLASSES
    edge = rng.random(n) < 0.2
    yaw[edge] = np.round(yaw[edge] / width) * width - math.pi
    reach = rng.uniform(0.0, 3.5, n)
    reach[rng.random(n) < 0.3] = 3.5  # ties
    return sx, sy, yaw, reach


FRAME = Frame.for_reach(Grid(-1.3, 0.7, 0.1, 270, 60), 3.5)


def both_ways(sx, sy, yaw, reach, half_angle):
    with kernel.numpy_only():
        ref = list(cone_classes(FRAME, sx, sy, yaw, reach, half_angle))
    return ref, list(cone_classes(FRAME, sx, sy, yaw, reach, half_angle))


@needs_compiled
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("half_angle", [math.radians(12.5), math.radians(7.5), math.radians(30.0)])
def test_heading_classes_are_numpy_s(seed, half_angle):
    ref, got = both_ways(*readings(seed, 500 + 700 * seed), half_angle)
    assert len(ref) == len(got) > 10
    for a, b in zip(ref, got):
        for f in FIELDS:
            assert same_bits(getattr(a, f), getattr(b, f)), f
        assert a.blocks == b.blocks


@needs_compiled
def test_the_compiled_rows_run(monkeypatch):
    calls = []
    rows = kernel.cone_rows
    monkeypatch.setattr(kernel, "cone_rows", lambda *a: calls.append(rows(*a)) or calls[-1])
    list(cone_classes(FRAME, *readings(1, 100), math.radians(12.5)))
    assert len(calls) == 1 and calls[0] is not None


@needs_compiled
@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.5])
def test_values_c_does_not_cover_go_to_numpy(bad):
    sx, sy, yaw, reach = readings(2, 300)
    reach[7] = bad
    assert kernel.cone_rows(FRAME, sx, sy, yaw, reach, *geometry.class_cos_sin()) is None
    if bad == -0.5:  # numpy's path: a negative reach (the same classes both ways)
        ref, got = both_ways(sx, sy, yaw, reach, math.radians(12.5))
        for a, b in zip(ref, got):
            assert all(same_bits(getattr(a, f), getattr(b, f)) for f in FIELDS)


@needs_compiled
def test_no_readings():
    empty = np.zeros(0)
    assert list(cone_classes(FRAME, empty, empty, empty, empty, 0.2)) == []


@needs_compiled
def test_needs_by_hand():
    """searchsorted(least, cell, 'right') is the count of least distances <= the cell; then the running max."""
    least = np.array([0.0, 0.5, 0.5, 1.2])
    cells = np.array([0.4, 0.5, 0.3, 2.0, 0.0, 1.2])
    # class 0: rows 0-3 -> counts 1, 3, 1, 4 -> 1, 3, 3, 4; class 1: rows 4-5 -> counts 1, 4
    need = kernel.cone_needs(cells, [0, 4], [4, 6], [least, least])
    assert need.tolist() == [1, 3, 3, 4, 1, 4]
    assert kernel.cone_needs(np.zeros(0), [], [], []).tolist() == []


EDGES = np.array([0.0, -0.0, np.pi, -np.pi, 2 * np.pi, -2 * np.pi, 3 * np.pi, -3 * np.pi, 1e300, -1e300, 5e-324])


@needs_compiled
def test_wrap_angle_is_numpy_s():
    rng = np.random.default_rng(0)
    near = np.concatenate([EDGES, np.nextafter(EDGES, np.inf), np.nextafter(EDGES, -np.inf)])
    a = np.concatenate(
        [near, near - np.pi, rng.uniform(-20, 20, 20000), rng.uniform(-1e6, 1e6, 2000), np.pi + 1e-16 * rng.random(99)]
    )
    assert same_bits(kernel.wrap_angle(a), wrap_angle(a))
    with np.errstate(invalid="ignore"):
        odd = np.array([np.inf, -np.inf, np.nan])
        assert same_bits(kernel.wrap_angle(odd), wrap_angle(odd))
    # by hand: -pi wraps to -pi, pi to -pi, 3 pi / 2 to -pi / 2 (numpy's float of it)
    assert kernel.wrap_angle(np.array([-np.pi, np.pi])).tolist() == [-np.pi, -np.pi]
    assert kernel.wrap_angle(np.array([1.5 * np.pi]))[0] == (1.5 * np.pi + np.pi) - 2 * np.pi - np.pi


def test_a_gate_of_no_least_change_passes_all():
    from certgrid.readers.presets import pioneer3dx

    sensors = pioneer3dx()  # its sonars are not gated
    gated = [dataclasses.replace(s, gate=True) for s in sensors]
    assert _Gate(sensors, GateSpec(None, 5.0), 0.1).passes_all()
    assert _Gate(gated, GateSpec(0.0, 0.0), 0.1).passes_all()
    assert not _Gate(gated, GateSpec(None, 5.0), 0.1).passes_all()
    assert not _Gate(gated, GateSpec(0.0, 5.0), 0.1).passes_all()


def numpy_origins(rx, ry, ryaw, sensor, mx, my):
    c, s = cos_sin(ryaw)
    return rx + c * mx[sensor] - s * my[sensor], ry + s * mx[sensor] + c * my[sensor]


@needs_compiled
@pytest.mark.parametrize("run", [1, 2, 16, 40])
def test_sensor_origins_are_numpy_s(run):
    """Runs of one robot yaw (cos_sin takes each run's once where runs are fewer than half the readings),
    0.0 and -0.0 in one run (equal values: sin(0.0) = +0.0 for both), mounts on the axes (zero products)."""
    if not kernel.same_trig():
        pytest.skip("the C library's cos and sin are not numpy's here")
    rng = np.random.default_rng(run)
    steps = 3000 // run
    ryaw = np.repeat(rng.uniform(-4.0, 4.0, steps), run)
    ryaw[: 2 * run] = np.repeat([0.0, -0.0], run)
    ryaw[run : run + run // 2] = 0.0  # a run of 0.0 then -0.0: one run of equal values
    n = len(ryaw)
    rx, ry = -rng.uniform(-1.0, 1.0, n), np.repeat(rng.uniform(-5.0, 5.0, steps), run)
    sensor = rng.integers(0, 4, n).astype(np.int32)
    mx, my = np.array([0.0, 0.2, -0.1, 0.0]), np.array([0.0, -0.0, 0.13, -0.05])
    ry[: 2 * run], sensor[: 2 * run] = -0.0, 1  # sy = -0 + s 0.2 + c (-0): -0 for s = -0, +0 for s = +0
    got = kernel.sensor_origins(rx, ry, ryaw, sensor, mx, my)
    ref = numpy_origins(rx, ry, ryaw, sensor, mx, my)
    assert got is not None and all(same_bits(a, b) for a, b in zip(got, ref))
    one_by_one = ry + np.sin(ryaw) * mx[sensor] + np.cos(ryaw) * my[sensor]
    assert same_bits(one_by_one, ref[1]) == (run == 1)  # the run of 0.0 and -0.0 shows (where runs are taken)
    ryaw[5] = np.nan  # not finite: numpy's path
    assert kernel.sensor_origins(rx, ry, ryaw, sensor, mx, my) is None


@needs_compiled
def test_headings_are_numpy_s():
    rng = np.random.default_rng(7)
    n = 5000
    ryaw = rng.uniform(-3.5, 3.5, n)
    ryaw[:20] = [np.pi, -np.pi, 0.0, -0.0, *(np.pi - 1e-16 * np.arange(16))]
    sensor = rng.integers(0, 3, n).astype(np.int32)
    myaw = np.array([0.0, np.pi / 2, -np.pi])
    bearing = rng.uniform(-2.0, 2.0, n).astype(np.float32)
    idx = np.flatnonzero(rng.random(n) < 0.9)
    ref = wrap_angle(ryaw[idx] + myaw[sensor[idx]] + bearing.astype(np.float64)[idx])
    assert same_bits(kernel.headings(idx, ryaw, sensor, myaw, bearing), ref)


@needs_compiled
def test_the_synthetic_corridor_is_placed_as_numpy_places_it():
    """pipeline._place's beams, compiled (sensor_origins, headings, cone_rows) and numpy's, field by field."""
    from certgrid.fusion.bench import CORRIDOR_BOUNDS, synthetic_sonar_log
    from certgrid.fusion.pipeline import _Counts, _place

    log, sensors = synthetic_sonar_log(5000, chunk=2048)
    frame = Frame.for_reach(Grid.covering(*CORRIDOR_BOUNDS, 0.1, snap=False), 3.0)
    out = []
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path):
            gate, counts = _Gate(sensors, GateSpec(0.0, 0.0), 0.1), _Counts()
            out.append([_place(log, sensors, c, frame, gate, counts) for c in log.chunks()])
    for a, b in zip(*out):
        for f in ("time", "sensor", "x", "y", "yaw", "range", "occupied"):
            assert same_bits(getattr(a, f), getattr(b, f)), f


@needs_compiled
def test_classes_kept_are_not_overwritten():
    """cone_rows reuses its arrays' block only when no array of an earlier call is alive."""
    half_angle = math.radians(12.5)
    kept = list(cone_classes(FRAME, *readings(1, 800), half_angle))
    copies = [(c.base.copy(), c.px.copy(), c.need.copy()) for c in kept]
    block = kernel._scratch.block
    again = list(cone_classes(FRAME, *readings(2, 900), half_angle))
    assert kernel._scratch.block is not block
    for c, (base, px, need) in zip(kept, copies):
        assert same_bits(c.base, base) and same_bits(c.px, px) and same_bits(c.need, need)
    del kept, again, c, block
    address = kernel._scratch.block.ctypes.data  # (a reference held here would keep the block from reuse)
    assert len(list(cone_classes(FRAME, *readings(3, 700), half_angle))) > 10
    assert kernel._scratch.block.ctypes.data == address  # none alive: the same pages again


@needs_compiled
def test_range_checks_are_numpy_s(monkeypatch):
    """pipeline._checked compiled (kernel.range_flags) and numpy's: the same flags, max ranges and counts (the
    drops in the same order); readings below min range, beyond max range, of clearing sensors, outside the poses."""
    from certgrid.fusion.bench import synthetic_sonar_log
    from certgrid.fusion.pipeline import _checked, _Counts

    log, sensors = synthetic_sonar_log(6000, chunk=2500)
    sensors = [
        dataclasses.replace(s, min_range=0.5 + 0.05 * (i % 3), no_return="clear" if i % 2 else s.no_return)
        for i, s in enumerate(sensors)
    ]
    log = dataclasses.replace(log, sensors=sensors, poses=log.poses.window(0.5, 30.0))
    ran, flags = [], kernel.range_flags
    monkeypatch.setattr(kernel, "range_flags", lambda *a: ran.append(flags(*a)) or ran[-1])
    out = []
    for numpy_path in (True, False):
        with kernel.numpy_only(numpy_path):
            counts = _Counts()
            got = [_checked(log, sensors, c, c.range, counts, None) for c in log.chunks()]
            out.append((got, counts))
    (ref, a), (got, b) = out
    assert len(ran) == 6 and ran[:3] == [None] * 3 and all(f is not None for f in ran[3:])  # numpy's, then C's
    for x, y in zip(ref, got):
        assert all(same_bits(u, v) for u, v in zip(x, y))
    assert list(a.dropped.items()) == list(b.dropped.items()) and len(a.dropped) == 3
    assert a.no_returns == b.no_returns > 0 and same_bits(a.of_sensor, b.of_sensor)
    assert a.beyond.keys() == b.beyond.keys() and all(same_bits(a.beyond[k], b.beyond[k]) for k in a.beyond)


@needs_compiled
def test_rows_twice_are_the_same():
    """The C function sets every output itself (its class counts too): a second call gives the same rows."""
    sx, sy, yaw, reach = readings(4, 600)
    first = kernel.cone_rows(FRAME, sx, sy, yaw, reach, *geometry.class_cos_sin())
    kept = [a.copy() if isinstance(a, np.ndarray) else a for a in first]
    del first
    second = kernel.cone_rows(FRAME, sx, sy, yaw, reach, *geometry.class_cos_sin())
    assert all(same_bits(a, b) if isinstance(a, np.ndarray) else a == b for a, b in zip(kept, second))
    assert sum(e - s for s, e in zip(second[7], second[8])) == 600
