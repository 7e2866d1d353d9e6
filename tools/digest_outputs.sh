#!/usr/bin/env bash
# SHA-256 of every output the tool makes from the bundled robots and scenarios: gains.json,
# the generated C, and each scenario's trajectory and telemetry (but its timing column) through the host firmware
# (lockstep), plus the Python reference loop of a seeded sweep.  Run it before and after a
# change that must not change any output and compare the two listings:
#
#     bash tools/digest_outputs.sh > before.txt   # on the old revision
#     bash tools/digest_outputs.sh > after.txt    # on the new one
#     diff before.txt after.txt                   # empty: byte-identical
#
# TWSBR overrides the command (default .venv/bin/twsbr).
set -euo pipefail
cd "$(dirname "$0")/.."
TWSBR=${TWSBR:-.venv/bin/twsbr}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
for robot in paper hoverboard; do
  $TWSBR synth --robot robots/$robot.toml -o "$out/$robot/gains.json" >/dev/null
  $TWSBR render --gains "$out/$robot/gains.json" -o "$out/$robot/gen" >/dev/null
  (cd "$out/$robot" && sha256sum gains.json gen/*.c gen/*.h | sed "s|  |  $robot/|")
done
for sc in scenarios/*.toml; do
  name=$(basename "$sc" .toml)
  $TWSBR hil --scenario "$sc" --gains "$out/paper/gains.json" -o "$out/hil/$name" >/dev/null
  (cd "$out/hil" && sha256sum "$name/trajectory.csv" | sed "s|  |  hil/|")
  # telemetry without its cycles column: on the host that is the step's wall time in ns
  echo "$(cut -d, -f1-4,6- "$out/hil/$name/telemetry.csv" | sha256sum | cut -d' ' -f1)  hil/$name/telemetry.csv (no cycles)"
done
$TWSBR sweep -n 8 --target python --duration 3 --gains "$out/paper/gains.json" --no-plot -o "$out/sweep" >/dev/null
(cd "$out" && sha256sum sweep/samples.csv)
