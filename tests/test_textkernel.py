"""The compiled reader of text logs' decimal numbers: it takes a token only where one IEEE
operation gives the float ``float()`` gives, and a CARMEN log reads to the same readings with it
and without it (``CERTGRID_NUMPY=1``)."""

import gzip

import numpy as np
import pytest
from conftest import REALDATA
from hypothesis import given, settings
from hypothesis import strategies as st

from certgrid.readers import ReadOptions, carmen, compiled

pytestmark = pytest.mark.skipif(compiled._textkernel is None, reason="the compiled reader was not built")


def fast(tokens: list[str]) -> list[float] | None:
    out = np.full(len(tokens), np.nan)
    return out.tolist() if compiled._textkernel.decimals(tokens, 0, len(tokens), out) else None


def same_float(a: float, b: float) -> bool:
    return np.float64(a).tobytes() == np.float64(b).tobytes()  # -0.0 is not 0.0


DECIMAL = st.from_regex(r"\A[+-]?[0-9]{0,12}(\.[0-9]{0,12})?([eE][+-]?[0-9]{1,3})?\Z")


@settings(max_examples=1000, deadline=None)
@given(DECIMAL)
def test_a_decimal_is_read_as_float_reads_it_or_left_to_it(text):
    try:
        want = float(text)
    except ValueError:
        want = None
    got = fast([text])
    if got is not None:  # taken: exactly float()'s value
        assert want is not None and same_float(got[0], want)


@pytest.mark.parametrize(
    "text, value",
    [
        ("3.78", 3.78),
        ("-0", -0.0),
        ("+.5", 0.5),
        ("5.", 5.0),
        ("0e999", 0.0),
        ("123456789012345", 123456789012345.0),  # 15 digits
        ("1.5E-21", 1.5e-21),  # 15 / 10^22
        ("1.5E-22", None),  # 15 / 10^23: left to float()
        ("9007199254740993e-22", None),  # 16 digits: left to float()
        ("1e23", None),  # 10^23 is not a double
        ("1_0", None),  # float() takes it: left to it
        ("nan", None),
        ("inf", None),
        ("0x10", None),
        ("1e", None),
        (".", None),
        ("", None),
        ("\u0661", None),  # a digit float() reads, not ASCII
        ("1 ", None),
    ],
)
def test_what_the_fast_path_takes(text, value):
    got = fast([text])
    if value is None:
        assert got is None
    else:
        assert got is not None and same_float(got[0], value) and same_float(float(text), value)


def test_one_token_it_leaves_leaves_the_whole_field_list():
    assert fast(["1.0", "2.5", "nan", "4"]) is None
    assert fast(["1.0", "2.5", "4"]) == [1.0, 2.5, 4.0]
    with compiled.numpy_only():
        assert compiled.decimals(["1.0"], 0, 1) is None  # the numpy path: numpy reads the tokens


def outcome(path, options=ReadOptions()):
    log = carmen.open_carmen(str(path), options)
    chunks = list(log.chunks())
    arrays = [np.concatenate([getattr(c, f) for c in chunks]) for f in ("time", "sensor", "range", "bearing")]
    return [a.tobytes() for a in arrays], [(s.name, s.x, s.y, s.yaw, s.max_range) for s in log.sensors], log.poses


INTEL = REALDATA / "radish-intel" / "intel-corrected.log.gz"


@pytest.mark.skipif(not INTEL.exists(), reason=f"{INTEL} absent")
def test_a_real_log_reads_the_same_compiled_and_in_numpy(tmp_path):
    """The Intel log's head, with odd ranges (no return, NaN, 16 digits) put in: the same readings."""
    with gzip.open(INTEL, "rt") as f:
        lines = [next(f).rstrip("\n") for _ in range(400)]
    odd = ["inf", "nan", "3.1415926535897932", "1e2", "0.000", "-0.5"]
    for k, i in enumerate(i for i, line in enumerate(lines) if line.startswith("FLASER")):
        tokens = lines[i].split()
        tokens[2 + k % 180] = odd[k % len(odd)]
        lines[i] = " ".join(tokens)
    path = tmp_path / "intel-head.log"
    path.write_text("\n".join(lines) + "\n")
    compiled_read = outcome(path)
    with compiled.numpy_only():
        numpy_read = outcome(path)
    assert compiled_read[:2] == numpy_read[:2]
    for a in ("time", "x", "y", "yaw"):
        np.testing.assert_array_equal(getattr(compiled_read[2], a), getattr(numpy_read[2], a))


def fast_columns(texts: list[str], fields=(7, 1, 2, 3)) -> list[list[float]] | None:
    got = compiled.columns(texts, fields)
    return None if got is None else got.tolist()


WHITESPACE = st.sampled_from([" ", "  ", "\t", "\x0b", "\x0c", "\x1c", "\x1f", "\r"])
FIELD = st.one_of(DECIMAL.filter(bool), st.sampled_from(["host", "nan", "1_0", "-inf", "\u00e9"]))


@settings(max_examples=500, deadline=None)
@given(st.lists(FIELD, min_size=0, max_size=11), WHITESPACE, st.booleans())
def test_a_line_s_fields_are_str_split_s_as_float_reads_them_or_left(fields, gap, leading):
    """A line taken gives exactly ``float()`` of ``str.split()``'s fields 7, 1, 2, 3 (whatever the ASCII
    whitespace between them); one of fewer fields, or with one of those fields not a plain decimal
    (or non-ASCII anywhere), is left to the caller."""
    line = (gap if leading else "") + gap.join(["ODOM", *fields])
    got = fast_columns([line])
    tokens = line.split()
    try:
        want = [float(tokens[f]) for f in (7, 1, 2, 3)]
    except (IndexError, ValueError):
        want = None
    if got is not None:
        assert want is not None and all(same_float(a, b) for a, b in zip(got[0], want))
    elif want is not None and line.isascii() and all(fast([tokens[f]]) is not None for f in (7, 1, 2, 3)):
        pytest.fail(f"left a line of plain decimals: {line!r}")


def test_columns_of_many_lines_and_what_stops_them():
    lines = [f"ODOM {k * 0.01:.3f} -{k}.5 0.{k} 0 0 0 {1e9 + k / 8:.4f} host {k}" for k in range(1000)]
    got = compiled.columns(lines, (7, 1, 2, 3))
    want = np.loadtxt(lines, dtype=np.float64, comments=None, usecols=(7, 1, 2, 3), ndmin=2)
    assert got.shape == (1000, 4) and got.tobytes() == want.tobytes()
    assert fast_columns(lines[:5] + ["ODOM 1 2 3 4 5 6"] + lines[5:]) is None  # a line of 7 fields
    assert fast_columns(lines + ["ODOM 1 2 3 4 5 6 1e400 h 1"]) is None  # a time float() reads as inf
    assert fast_columns([]) == [] and fast_columns(["1 2"], (1, 0)) == [[2.0, 1.0]]
    with pytest.raises(ValueError):
        compiled._textkernel.columns(["1 2"], (1, 1), np.empty((1, 2)))
    with compiled.numpy_only():
        assert compiled.columns(lines, (7, 1)) is None  # the switch turns it off


def test_odom_batches_read_the_same_with_and_without_the_compiled_reader():
    lines = [f"ODOM {k * 0.01:.3f} -{k}.5 0.{k % 10} 0 0 0 {1e9 + k / 8:.4f} host {k}" for k in range(300)]
    lines[7] = lines[7].replace(" 0 0 0 ", " 0 0 0x0 ")  # an unused field: taken by both
    compiled_rows = carmen._odom_columns(lines)
    with compiled.numpy_only():
        numpy_rows = carmen._odom_columns(lines)
    assert compiled_rows is not None and compiled_rows.tobytes() == numpy_rows.tobytes()
