"""``certgrid info``: format, topics, sensors with where each value came from, what is skipped."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import ros_recording as rr
from click.testing import CliRunner

from certgrid.cli.info import info
from certgrid.cli.main import cli
from certgrid.fusion.describe import bench_text, describe_log, describe_text, method_docs, methods_text
from certgrid.fusion.options import BuildOptions

TIAGO = Path(__file__).parents[1] / ".." / "shared" / "realdata" / "tiago-ros1"


def run(*args):
    return CliRunner().invoke(info, [str(a) for a in args])


def test_info_text_for_an_mcap(tmp_path):
    res = run(rr.write_mcap(tmp_path / "run.mcap"))
    assert res.exit_code == 0, res.output
    out = res.output
    assert "format: mcap (reader mcap" in out
    assert "time span: 100.000 .. 102.750 s (duration 2.750 s)" in out
    assert "/scan  sensor_msgs/LaserScan  6 messages -> readings (29 readings)" in out
    assert "/tf_static  tf2_msgs/TFMessage  1 message -> mounts" in out
    assert "sonar0: sonar, 6 readings (topic /sonar, frame_id sonar0)" in out
    assert "mount: x 0.125 m, y 0.0625 m, yaw 28.65 deg (0.5 rad)  [tf_static base_link -> sonar0]" in out
    assert "lobe: half-angle 14.32 deg (0.25 rad)  [log /sonar (field_of_view / 2)]" in out
    assert "pose source: /odom (nav_msgs/Odometry), 6 poses, 100.000 .. 102.500 s" in out
    assert "1 NaN range" in out


def test_info_text_for_a_csv_says_what_each_column_is_used_as():
    res = run(Path(__file__).parents[1] / "sample_logs" / "corridor.csv")
    assert res.exit_code == 0, res.output
    assert "  sensor column  reading  5008 messages -> readings\n" in res.output
    assert "  x, y, yaw columns  pose  313 messages -> poses\n" in res.output  # was "-> ?"


def test_info_json_lists_sensors_that_cannot_be_placed(tmp_path):
    recs = [r for r in rr.recording(rr.ROS2) if r[0] == "/sonar"]  # no poses, no mounts
    res = run(rr.write_mcap(tmp_path / "bare.mcap", recs), "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["format"] == "mcap" and doc["reader"] == "mcap" and doc["reading_count"] == 12
    assert [s["name"] for s in doc["sensors"]] == ["sonar0", "sonar1"]
    assert doc["sensors"][0]["missing"] == ["x", "y", "yaw"]
    assert doc["unplaced_sensors"] == {"sonar0": ["x", "y", "yaw"], "sonar1": ["x", "y", "yaw"]}
    assert doc["pose_source"] is None and doc["poses"] == 0
    assert doc["skipped"] == {"no pose track: a build has nothing to place readings with": 12}
    assert doc["span"] == [100.25, 102.75] and doc["duration"] == 2.5


def test_info_merges_the_config(tmp_path):
    recs = [r for r in rr.recording(rr.ROS2) if r[0] in ("/sonar", "/odom")]
    log = rr.write_mcap(tmp_path / "run.mcap", recs)
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[sensors.sonar0]\nx = 0.2\ny = 0.1\nyaw_deg = 90.0\n")
    doc = json.loads(run(log, "--config", cfg, "--json").output)
    s0, s1 = doc["sensors"]
    assert (s0["x"], s0["y"]) == (0.2, 0.1) and s0["yaw"] == pytest.approx(1.5707963)
    assert s0["source"]["x"] == "config" and s0["source"]["half_angle"] == "log /sonar (field_of_view / 2)"
    assert s0["missing"] == [] and s1["missing"] == ["x", "y", "yaw"]
    assert doc["config"] == str(cfg)
    text = run(log, "--config", cfg).output
    assert "sonar1: sonar" in text and "cannot be placed: missing x, y, yaw" in text


def test_info_carmen_and_topic_selection(tmp_path):
    path = rr.write_carmen(tmp_path / "run.log.gz", gz=True)
    res = run(path, "--topics", "SONAR")
    assert res.exit_code == 0, res.output
    assert "format: carmen" in res.output
    assert "ROBOTLASER1  CARMEN ROBOTLASER1  6 messages -> poses" in res.output
    assert "sonar1: sonar, 6 readings" in res.output and "robotlaser1" not in res.output.split("sensors")[1]


def test_info_bad_input_is_one_line_exit_1(tmp_path):
    path = rr.write_mcap(tmp_path / "run.mcap")
    res = run(path, "--topics", "/nope")
    assert res.exit_code == 1
    assert (
        res.output.strip() == f"certgrid: {path}: topic /nope is not in the log "
        "(topics: /odom, /scan, /sonar, /tf_static)"
    )
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\x00\x01garbage")
    res = run(junk)
    assert res.exit_code == 1 and "not a log format certgrid reads" in res.output


def test_info_real_sonar_bag():
    bag = TIAGO / "sonar.bag"
    if not bag.exists():
        pytest.skip(f"real data {bag} not present")
    doc = json.loads(run(bag, "--json").output)
    assert doc["format"] == "ros1 bag" and doc["reading_count"] == 609
    assert [s["readings"] for s in doc["sensors"]] == [203, 203, 203]
    assert all(s["half_angle"] == 0.25 and s["max_range"] == 1.0 for s in doc["sensors"])
    assert doc["topics"] == [
        {"topic": "/sonar_base", "type": "sensor_msgs/Range", "count": 609, "used_as": "readings", "readings": 609}
    ]


# --- the options that change what a build reads ----------------------------------------------------

CORRIDOR = Path(__file__).parents[1] / "sample_logs" / "corridor.csv"


def test_info_takes_max_range_and_says_where_it_came_from():
    res = run(CORRIDOR, "--max-range", "2.5")
    assert res.exit_code == 0, res.output
    assert "range: 0 m .. 2.5 m  [--max-range; preset pioneer3dx]" in res.output
    doc = json.loads(run(CORRIDOR, "--max-range", "2.5", "--json").output)
    assert doc["schema"] == 1
    assert {s["max_range"] for s in doc["sensors"]} == {2.5}
    assert doc["sensors"][0]["source"]["max_range"] == "max_range"  # the JSON holds the library's words


def test_info_takes_a_start_end_window_as_build_does():
    whole = json.loads(run(CORRIDOR, "--json").output)
    res = run(CORRIDOR, "--start", "10", "--end", "20")
    assert res.exit_code == 0, res.output
    assert "outside the --start/--end window" in res.output
    doc = json.loads(run(CORRIDOR, "--start", "10", "--end", "20", "--json").output)
    assert 0 < doc["reading_count"] < whole["reading_count"]
    assert doc["skipped"]["outside the start/end window"] == whole["reading_count"] - doc["reading_count"]
    assert 9.0 <= doc["pose_span"][0] and doc["pose_span"][1] <= 21.0
    bad = run(CORRIDOR, "--start", "20", "--end", "10")
    assert bad.exit_code == 2 and "must be after --start 20" in bad.output


def test_info_takes_clock_jumps(tmp_path):
    log = tmp_path / "jump.csv"
    log.write_text("time,x,y,yaw,sensor,range\n0,1,3,0,,\n5,2,3,0,,\n1,,,,s0,1.0\n3,,,,s0,1.2\n2,,,,s0,1.1\n")
    sort = json.loads(run(log, "--json").output)
    assert sort["reordered"] == 1 and sort["reading_count"] == 3
    drop = run(log, "--clock-jumps", "drop")
    assert drop.exit_code == 0, drop.output
    assert "1 clock jumped backwards (--clock-jumps drop)" in drop.output
    assert json.loads(run(log, "--clock-jumps", "drop", "--json").output)["reading_count"] == 2
    assert run(log, "--clock-jumps", "never").exit_code == 2


def test_info_takes_the_poses_of_another_log(tmp_path):
    readings = tmp_path / "readings.csv"
    readings.write_text("time,sensor,range\n" + "".join(f"{t / 10},sonar0,1.5\n" for t in range(20)))
    poses = tmp_path / "poses.csv"
    poses.write_text("time,x,y,yaw\n" + "".join(f"{t / 10},{t / 10},3,0\n" for t in range(20)))
    alone = json.loads(run(readings, "--robot", "pioneer3dx", "--json").output)
    assert alone["poses"] == 0 and alone["pose_source"] is None
    res = run(readings, "--robot", "pioneer3dx", "--poses", poses, "--json", "-q")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["poses"] == 20 and doc["pose_source"] == f"x, y, yaw columns of {poses}"
    assert doc["skipped"] == {}
    assert "pose source: none" in run(readings, "--robot", "pioneer3dx").output  # was a traceback
    text = run(readings, "--robot", "pioneer3dx", "--poses", poses).output
    assert f"pose source: x, y, yaw columns of {poses}, 20 poses" in text
    missing = run(readings, "--poses", tmp_path / "nope.csv")
    assert missing.exit_code == 1 and "nope.csv: no such file or folder" in missing.output


def test_info_topics_help_covers_carmen_and_csv():
    text = run("--help").output
    assert "CARMEN log, these line types" in " ".join(text.split()) and "CSV log, these sensor" in " ".join(
        text.split()
    )


def test_describe_text_and_methods_text_from_python():
    log = Path(__file__).parents[1] / "sample_logs" / "corridor.csv"
    text = describe_text(describe_log(str(log), BuildOptions(start=1000.0)))
    assert text.startswith(f"log: {log}\nformat: csv") and "--" not in text
    assert "  5008 outside the start/end window" in text
    assert text == run(log, "--start", "1000").output.rstrip("\n").replace("--start/--end", "start/end")
    methods = methods_text(method_docs())
    assert methods.startswith("bayes: ") and "none (preset has no effect)" in methods
    assert methods_text(method_docs(), option=lambda name: f"--{name}") == CliRunner().invoke(
        cli, ["methods"]
    ).output.rstrip("\n")


def test_bench_text_is_what_bench_prints(monkeypatch):
    from certgrid.cli import bench as bench_cli
    from certgrid.fusion.bench import bench_methods

    rows = bench_methods(2000, ["bayes", "fuzzy"], 1)
    monkeypatch.setattr(bench_cli, "bench_methods", lambda *args: rows)
    text = bench_text(rows)
    lines = text.splitlines()
    assert lines[0].startswith(f"machine: {rows[0]['cpu']} (") and lines[1].startswith("bayes: ")
    assert lines[-1].startswith("fuzzy / bayes = ")
    assert CliRunner().invoke(cli, ["bench", "-m", "bayes,fuzzy"]).output == text + "\n"


def test_info_lists_sensors_in_natural_order_and_no_zero_stamps_at_a_recording_start():
    """sonar2 before sonar10; a recording that starts at time 0 has stamp 0 there, which is no defect."""
    out = describe_text(describe_log(str(Path(__file__).resolve().parents[1] / "sample_logs" / "corridor.bag")))
    names = [line.split(":")[0].strip() for line in out.splitlines() if line.startswith("  sonar")]
    assert names == [f"sonar{k}" for k in range(16)]
    assert "zero stamp" not in out
