#!/usr/bin/env bash
# Runs the Anthrob system: builds what is missing, starts the supervisor on the deployment file
# (sim, can-gateway, planner, observer, controller, one muscle node per muscle), runs the
# trajectory with the chosen controller, stops everything, and prints the run's result row and
# per-process cycle statistics. The results folder gets results.json, processes.json,
# trace.txt and error.png. Ctrl-C stops the run cleanly (the partial run is still reported).
#
#   deploy/launch.sh [--robot FILE] [--model FILE] [--controller cfc|dsc|ad-jf|ad-mf|ad-jfmf]
#                    [--mode realtime|lockstep] [--cycles N] [--bus emulated|socketcan:IFACE]
#                    [--deployment FILE] [--prefix P] [--out DIR]
#
# Defaults: deploy/anthrob.toml (full arm, ad-jfmf, real time, emulated bus, the paper's
# trajectory), results in results/<date>-<controller>/.
set -euo pipefail
cd "$(dirname "$0")/.."

deployment=deploy/anthrob.toml
robot=""
model=""
out=""
sup_args=()
controller=""
while [ $# -gt 0 ]; do
    case "$1" in
        -h|--help) ;;
        *) [ $# -ge 2 ] || { echo "launch.sh: \`$1\` needs a value (see --help)" >&2; exit 2; } ;;
    esac
    case "$1" in
        --robot) robot=$2; shift 2 ;;
        --model) model=$2; shift 2 ;;
        --controller) controller=$2; sup_args+=(--controller "$2"); shift 2 ;;
        --mode|--cycles|--bus|--prefix) sup_args+=("$1" "$2"); shift 2 ;;
        --deployment) deployment=$2; shift 2 ;;
        --out) out=$2; shift 2 ;;
        -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
        *) echo "launch.sh: unknown argument \`$1\` (see --help)" >&2; exit 2 ;;
    esac
done
if [ -n "$robot" ]; then
    sup_args+=(--robot "$robot")
    # the model learnt for this robot, unless one is given
    [ -n "$model" ] || model="deploy/models/$(basename "${robot%.toml}").json"
fi
[ -n "$model" ] && sup_args+=(--model "$model")
for f in "$deployment" ${robot:+"$robot"} ${model:+"$model"}; do
    [ -f "$f" ] || { echo "launch.sh: no such file: $f" >&2; exit 2; }
done
[ -n "$out" ] || out="results/$(date +%Y%m%d-%H%M%S)-${controller:-default}"

echo "launch.sh: building (cargo build --release)"
cargo build --release --quiet --bins -p supervisor -p sim -p can-gateway -p planner -p observer \
    -p controller -p muscle-node -p anthrob

# Ctrl-C reaches the supervisor (which stops the processes in order); this script then reports
trap 'true' INT TERM
status=0
target/release/supervisor --deployment "$deployment" --out "$out" --no-table "${sup_args[@]}" || status=$?
trap - INT TERM
if [ -f "$out/trace.txt" ] && [ -f "$out/processes.json" ]; then
    target/release/anthrob report "$out"
fi
exit "$status"
