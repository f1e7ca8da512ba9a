#!/usr/bin/env bash
# Starts the system (sim, can-gateway, planner, observer, controller, one muscle node per muscle)
# over iceoryx2 and the emulated CAN bus, runs the trajectory for --cycles cycles, stops
# everything and leaves nothing in /dev/shm. (The supervisor that will own this is not built
# yet; this script is the interim launcher.)
#
#   deploy/launch.sh [--robot FILE] [--model FILE] [--controller NAME] [--mode lockstep|realtime]
#                    [--cycles N] [--prefix P]
set -euo pipefail
cd "$(dirname "$0")/.."

robot=deploy/robots/anthrob.toml
model=""
controller=ad-jfmf
mode=realtime
cycles=15000
prefix="run$$"
while [ $# -gt 0 ]; do
    case "$1" in
        --robot) robot=$2; shift 2 ;;
        --model) model=$2; shift 2 ;;
        --controller) controller=$2; shift 2 ;;
        --mode) mode=$2; shift 2 ;;
        --cycles) cycles=$2; shift 2 ;;
        --prefix) prefix=$2; shift 2 ;;
        -h|--help) sed -n '2,9p' "$0"; exit 0 ;;
        *) echo "launch.sh: unknown argument \`$1\` (see --help)" >&2; exit 2 ;;
    esac
done
[ -n "$model" ] || model="deploy/models/$(basename "${robot%.toml}").json"
for f in "$robot" "$model"; do
    [ -f "$f" ] || { echo "launch.sh: no such file: $f" >&2; exit 2; }
done

cargo build --release --quiet -p sim -p can-gateway -p planner -p observer -p controller -p muscle-node
bin=target/release
muscles=$(grep -c '^\[\[muscles\]\]' "$robot")

# stale files of an earlier run with this prefix (its processes are gone)
rm -f /dev/shm/anthrob_"${prefix}"_* 2>/dev/null || true

pids=()
cleanup() {
    for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    rm -f /dev/shm/anthrob_"${prefix}"_* 2>/dev/null || true
}
trap cleanup EXIT INT TERM

"$bin/sim" --prefix "$prefix" --robot "$robot" & pids+=($!)
"$bin/planner" --prefix "$prefix" --robot "$robot" & pids+=($!)
"$bin/observer" --prefix "$prefix" --robot "$robot" & pids+=($!)
"$bin/controller" --prefix "$prefix" --robot "$robot" --model "$model" --controller "$controller" & pids+=($!)
for ((i = 0; i < muscles; i++)); do
    "$bin/muscle-node" --prefix "$prefix" --robot "$robot" --muscle "$i" --controller "$controller" --mode "$mode" & pids+=($!)
done
echo "launch.sh: $((muscles + 5)) processes, prefix $prefix, $mode, $cycles cycles of $controller on $robot"
"$bin/can-gateway" --prefix "$prefix" --robot "$robot" --cycles "$cycles" --mode "$mode"
