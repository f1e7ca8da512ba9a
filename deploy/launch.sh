#!/usr/bin/env bash
# Starts the system (sim, can-gateway, planner, observer, controller, one muscle node per muscle)
# over iceoryx2 and the emulated CAN bus, runs the trajectory for --cycles cycles, stops
# everything and leaves nothing in /dev/shm. (The supervisor that will own this is not built
# yet; this script is the interim launcher.)
#
#   deploy/launch.sh [--robot FILE] [--model FILE] [--controller NAME] [--mode lockstep|realtime]
#                    [--cycles N] [--prefix P] [--tui]
#
# --tui: the terminal dashboard (anthrob-tui) in the foreground, the processes' output in
# /tmp/anthrob-PREFIX.log; quitting the dashboard (q) stops the system.
set -euo pipefail
cd "$(dirname "$0")/.."

robot=deploy/robots/anthrob.toml
model=""
controller=ad-jfmf
mode=realtime
cycles=15000
prefix="run$$"
tui=0
while [ $# -gt 0 ]; do
    case "$1" in
        --robot) robot=$2; shift 2 ;;
        --model) model=$2; shift 2 ;;
        --controller) controller=$2; shift 2 ;;
        --mode) mode=$2; shift 2 ;;
        --cycles) cycles=$2; shift 2 ;;
        --prefix) prefix=$2; shift 2 ;;
        --tui) tui=1; shift ;;
        -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
        *) echo "launch.sh: unknown argument \`$1\` (see --help)" >&2; exit 2 ;;
    esac
done
[ -n "$model" ] || model="deploy/models/$(basename "${robot%.toml}").json"
for f in "$robot" "$model"; do
    [ -f "$f" ] || { echo "launch.sh: no such file: $f" >&2; exit 2; }
done

cargo build --release --quiet -p sim -p can-gateway -p planner -p observer -p controller -p muscle-node
[ "$tui" = 0 ] || cargo build --release --quiet -p tui
bin=target/release
muscles=$(grep -c '^\[\[muscles\]\]' "$robot")

# stale files of an earlier run with this prefix (its processes are gone)
rm -f /dev/shm/anthrob_"${prefix}"_* 2>/dev/null || true

if [ "$tui" = 1 ]; then
    # the terminal is the dashboard's: the processes write to a log (fd 3, 4: the terminal)
    log="/tmp/anthrob-$prefix.log"
    echo "launch.sh: the processes' output goes to $log"
    exec 3>&1 4>&2 >"$log" 2>&1
fi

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
if [ "$tui" = 1 ]; then
    "$bin/can-gateway" --prefix "$prefix" --robot "$robot" --cycles "$cycles" --mode "$mode" & pids+=($!)
    "$bin/anthrob-tui" --prefix "$prefix" --robot "$robot" >&3 2>&4
else
    "$bin/can-gateway" --prefix "$prefix" --robot "$robot" --cycles "$cycles" --mode "$mode"
fi
