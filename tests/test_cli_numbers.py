"""Number options must be finite: click's FloatRange lets nan through every bound (and inf
through open ones), and a nan decay or prior used to make a map of NaN cells, exit 0."""
import pytest

from conftest import ROOT, files_in

CORRIDOR = ROOT / "sample_logs" / "corridor.csv"


@pytest.mark.parametrize("args", [
    ["build", CORRIDOR, "--decay", "nan"],
    ["build", CORRIDOR, "--decay", "inf"],
    ["build", CORRIDOR, "-r", "inf"],
    ["build", CORRIDOR, "--max-range", "nan"],
    ["build", CORRIDOR, "--free-thresh", "nan"],
    ["build", CORRIDOR, "--snapshot-every", "nan"],
    ["build", CORRIDOR, "--start", "nan"],
    ["fuse", CORRIDOR, CORRIDOR, "--prior", "nan"],
    ["bench", "--size", "inf"],
])
def test_nan_and_inf_are_usage_errors(tmp_path, run, args):
    result = run(*args, "-o", tmp_path / "out") if args[0] != "bench" else run(*args)
    assert result.exit_code == 2
    assert "is not a finite number" in result.stderr
    assert "Traceback" not in result.stderr
    assert files_in(tmp_path / "out") == []
