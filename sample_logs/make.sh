#!/bin/sh
# Regenerate every sample file in this folder from scratch.
# Needs certgrid installed (pip install -e ..); run from anywhere.
set -eu
cd "$(dirname "$0")"

# The ground-truth world (corridor_world.pgm + .yaml) and the path along its centre.
python make_world.py .

# The config that goes beside the log.
cat > corridor.toml <<'TOML'
# Pioneer 3-DX with its 16-sonar ring (seed 002 §4), 10 cm cells.
[grid]
resolution = 0.1
[robot]
preset = "pioneer3dx"
TOML

# The simulated sonar log: one pass down the corridor at 0.4 m/s, 16 sonars at 5 Hz.
certgrid simulate corridor_world.yaml --robot pioneer3dx --path corridor_path.csv --speed 0.4 --rate 5 --noise 0.01 --sensor-range 5.0 --seed 0 -o corridor.csv --overwrite
