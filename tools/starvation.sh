#!/usr/bin/env bash
# CPU starvation: the software-in-the-loop sim flight (the threaded runtime over UDP and a pty,
# real time) with every core saturated by busy loops of another process, once with the MAVLink
# threads at normal priority and once at SCHED_FIFO 20 ([flight] realtime_priority), then the
# same unloaded. Prints the setpoint stream's rate and longest gap, the frames GazeLNN dropped
# and the failsafe events of each flight.
#
#   tools/starvation.sh [SECONDS]     (default 30 s of mission per flight; needs a release build)
set -euo pipefail
cd "$(dirname "$0")/.."

seconds=${1:-30}
bin=target/release/gazepilot
dir=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$dir"' EXIT

flight() { # NAME PRIORITY LOAD
  sed "s/^\[flight\]$/[flight]\nrealtime_priority = $2/" firmware-config/sim.toml >"$dir/$1.toml"
  local busy=()
  if [ "$3" = loaded ]; then
    for _ in $(seq "$(nproc)"); do
      sh -c 'while :; do :; done' &
      busy+=($!)
    done
  fi
  "$bin" sim --config "$dir/$1.toml" --executor sil --seconds "$seconds" --json >"$dir/$1.json"
  [ ${#busy[@]} -eq 0 ] || kill "${busy[@]}"
  python3 - "$1" "$dir/$1.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[2]))
print(f"{sys.argv[1]:<22} setpoints {s['setpoint_rate_hz']:5.1f} Hz, longest gap "
      f"{s['max_setpoint_gap_ms']:4.0f} ms (PX4 saw {s['max_setpoint_gap_sim_ms']:4.0f} ms), "
      f"frames {s['frames']} (GazeLNN {s['attention_frames']}, dropped {s['dropped_frames']}), "
      f"failsafe events {s['failsafe_events']}, held steps {s['held_steps']}, "
      f"offboard losses {s['offboard_losses']}, goal {'reached' if s['goal_reached'] else 'not reached'}")
PY
}

flight "unloaded" 0 quiet
flight "loaded, normal" 0 loaded
flight "loaded, SCHED_FIFO 20" 20 loaded
