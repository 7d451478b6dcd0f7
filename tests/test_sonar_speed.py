"""The sonar path's cone blocks: tight templates cut to each block's reach, every lobe cell kept.

Speed is measured by ``certgrid bench`` (ratios in one run), not here; these tests pin what makes
it fast (few template cells outside the lobes, blocks of about BLOCK_PAIRS pairs) and what must
not change (every lobe cell of every reading, once, with its exact rho and theta).
"""

import math

import numpy as np
import pytest

from certgrid.fusion import geometry
from certgrid.fusion.bench import machine, synthetic_sonar_log
from certgrid.fusion.geometry import BLOCK_PAIRS, HEADING_CLASSES, Frame, Grid, cone_blocks


def exact(grid, sx, sy, yaw, cells):
    """(rho, theta) in float64 of flat grid cells seen from a sensor (theta wrapped to [-pi, pi))."""
    i, j = np.divmod(cells, grid.width)
    cx = grid.origin_x + (j + 0.5) * grid.resolution
    cy = grid.origin_y + (i + 0.5) * grid.resolution
    theta = (np.arctan2(cy - sy, cx - sx) - yaw + math.pi) % (2 * math.pi) - math.pi
    return np.hypot(cx - sx, cy - sy), theta


def lobe_cells(grid, sx, sy, yaw, reach, half):
    every = np.arange(grid.width * grid.height)
    rho, theta = exact(grid, sx, sy, yaw, every)
    return set(every[(rho <= reach) & (np.abs(theta) <= half)].tolist())


def readings(seed, n, grid, spread=1.5):
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = grid.bounds
    sx = rng.uniform(x0, x1, n)
    sy = rng.uniform(y0, y1, n)
    width = 2 * math.pi / HEADING_CLASSES
    # headings on class boundaries and their float neighbours, on the axes, wrapped or not
    edges = (rng.integers(-HEADING_CLASSES, HEADING_CLASSES, n) * width - math.pi) * rng.choice([1.0, 1 + 1e-15], n)
    yaw = np.where(rng.random(n) < 0.5, edges, rng.uniform(-3 * math.pi, 3 * math.pi, n))
    yaw[: min(n, 4)] = [0.0, math.pi / 2, -math.pi, math.pi][: min(n, 4)]
    # reaches on exact cell multiples too (a template's prefix ends at a cell's least distance)
    reach = np.where(rng.random(n) < 0.3, rng.integers(1, 15, n) * grid.resolution, rng.uniform(0.02, spread, n))
    return sx, sy, yaw, reach


def footprints(frame, sx, sy, yaw, reach, half):
    """{reading: {grid cell: (rho, theta)}} of every block cell inside the grid, and the blocks."""
    grid, pad, wp = frame.grid, frame.pad, frame.shape[1]
    found = {k: {} for k in range(len(sx))}
    blocks = list(cone_blocks(frame, sx, sy, yaw, reach, half))
    for blk in blocks:
        i, j = np.divmod(blk.cell, wp)
        i, j = i - pad, j - pad
        inside = (i >= 0) & (i < grid.height) & (j >= 0) & (j < grid.width)
        for row, r in enumerate(blk.reading.tolist()):
            keep = inside[row]
            cells = (i[row][keep] * grid.width + j[row][keep]).tolist()
            assert len(set(cells)) == len(cells), "a template holds a cell twice"
            found[r].update(zip(cells, zip(blk.rho[row][keep].tolist(), blk.theta[row][keep].tolist())))
    return found, blocks


@pytest.mark.parametrize("seed", range(6))
def test_every_lobe_cell_of_every_reading_with_its_exact_rho_and_theta(seed):
    grid = Grid(-1.3, 0.7, 0.1, 40, 30)
    half = math.radians([2.0, 12.5, 15.0, 30.0, 45.0, 60.0][seed])
    sx, sy, yaw, reach = readings(seed, 60, grid)
    frame = Frame.for_reach(grid, 1.5)
    found, blocks = footprints(frame, sx, sy, yaw, reach, half)
    rows = np.concatenate([b.reading for b in blocks])
    assert sorted(rows.tolist()) == list(range(len(sx)))  # each reading in one block, once
    for k in range(len(sx)):
        want = lobe_cells(grid, sx[k], sy[k], yaw[k], reach[k], half)
        assert want <= set(found[k]), f"reading {k}: a lobe cell is missing"
        cells = np.array(sorted(want), dtype=np.int64)
        rho, theta = exact(grid, sx[k], sy[k], yaw[k], cells)
        got = np.array([found[k][c] for c in cells.tolist()]).reshape(-1, 2)
        np.testing.assert_allclose(got[:, 0], rho, atol=1e-5)
        np.testing.assert_allclose(got[:, 1], theta, atol=1e-5)


def test_a_block_drops_only_template_cells_beyond_all_its_readings_reach():
    grid = Grid(0.0, 0.0, 0.05, 120, 120)
    sx, sy, yaw, reach = readings(11, 3000, grid, spread=2.5)
    frame = Frame.for_reach(grid, 2.5)
    res, wp = grid.resolution, frame.shape[1]
    cut = 0
    for blk in cone_blocks(frame, sx, sy, yaw, reach, math.radians(12.5)):
        m = len(blk.offset)
        assert blk.rho.shape == blk.theta.shape == (len(blk.reading), m)
        assert blk.rho.size <= BLOCK_PAIRS or len(blk.reading) == 1
        r = blk.reading
        # the whole template of the block's heading class and reach, in the same cell order
        turns = np.floor((yaw[r[0]] + math.pi) / (2 * math.pi / HEADING_CLASSES))
        heading = int(turns) % HEADING_CLASSES
        radius = -(-math.ceil(float(reach[r].max() / res)) // geometry.RADIUS_STEP) * geometry.RADIUS_STEP
        offset = geometry._class_offsets(math.radians(12.5), radius, heading, wp, res)[0]
        assert (offset[:m] == blk.offset).all()
        dropped = offset[m:]
        cut += len(dropped) * len(r)
        if len(dropped):
            base = blk.base[:, None] + dropped[None, :]
            i, j = np.divmod(base, wp)
            cx = grid.origin_x + (j - frame.pad + 0.5) * res
            cy = grid.origin_y + (i - frame.pad + 0.5) * res
            dist = np.hypot(cx - sx[r][:, None], cy - sy[r][:, None])
            assert (dist > reach[r][:, None]).all(), "a dropped cell lies within a reading's reach"
    assert cut > 0  # the test saw blocks cut short


def test_templates_are_tight_on_the_benchmark_corridor():
    """The benchmark's sonar log scatters under twice its footprint (the pairs that change a cell):
    2.23 times with 32 heading classes and whole templates a block, 1.88 with blocks cut to their
    readings' reach."""
    from certgrid.fusion import METHODS
    from certgrid.fusion.bench import CORRIDOR_BOUNDS
    from certgrid.fusion.pipeline import GateSpec, GridSpec, build_map

    log, sensors = synthetic_sonar_log(100_000)
    r = build_map(log, sensors, METHODS["bayes"], {}, grid=GridSpec(0.1, CORRIDOR_BOUNDS), gate=GateSpec(0.0, 0.0))
    assert r.info["cell_updates"] < 2.0 * r.info["footprint_cells"]


def test_bench_names_the_machine(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Some CPU 9000\nflags\t\t: fpu sse4_2 avx avx2 fma avx512f\n")
    m = machine(str(info))
    assert m["cpu"] == "Some CPU 9000"
    assert m["cpu_flags"] == ["sse4_2", "avx", "avx2", "fma", "avx512f"]
    assert m["numpy"] == np.__version__
    bare = machine(str(tmp_path / "absent"))
    assert bare["cpu"] and bare["cpu_flags"] is None
