#!/usr/bin/env bash
# Watches (and, where the robot allows it, commands) a system that runs on another host:
# starts this host's side of the tunnel (services/tunnel), a recorder of what comes over it,
# and the terminal dashboard. The robot's host runs `deploy/launch.sh --tunnel FILE`; both use
# the same tunnel file (deploy/tunnel.toml: the robot connects to this host's [remote] listen
# endpoint). `anthrob ctl --prefix P safe-stop` on this host goes through the tunnel; a safe
# stop on the robot's host never depends on it. Quitting the dashboard (q) stops the tunnel
# and the recorder; the system on the robot goes on.
#
#   deploy/remote.sh [--tunnel FILE] [--prefix P] [--out DIR] [--no-record] [--no-tui]
#                    [--robot FILE] [--bin-dir DIR]
#
# --out DIR: where the recording goes (default: a new results/remote-<UTC date>-<time>/);
# the link's losses are marked in it (the recorder's metadata `link_gaps`, the link_status
# channel).
# --no-tui: no dashboard; runs until Ctrl-C.
#
# Exit status: 0 done; 2 bad input; 1 the tunnel failed.
set -euo pipefail
here=$PWD
mine() { case "$1" in /*) printf '%s' "$1" ;; *) printf '%s' "$here/$1" ;; esac; }
cd "$(dirname "$0")/.."

tunnel=deploy/tunnel.toml
prefix=anthrob
out=""
record=1
tui=1
robot=deploy/robots/anthrob.toml
bin=""
while [ $# -gt 0 ]; do
    case "$1" in
        -h|--help|--no-record|--no-tui) ;;
        *) [ $# -ge 2 ] || { echo "remote.sh: \`$1\` needs a value (see --help)" >&2; exit 2; } ;;
    esac
    case "$1" in
        --tunnel) tunnel=$(mine "$2"); shift 2 ;;
        --prefix) prefix=$2; shift 2 ;;
        --out) out=$(mine "$2"); shift 2 ;;
        --robot) robot=$(mine "$2"); shift 2 ;;
        --bin-dir) bin=$(mine "$2"); shift 2 ;;
        --no-record) record=0; shift ;;
        --no-tui) tui=0; shift ;;
        -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
        *) echo "remote.sh: unknown argument \`$1\` (see --help)" >&2; exit 2 ;;
    esac
done
for f in "$tunnel" "$robot"; do
    [ -f "$f" ] || { echo "remote.sh: no such file: $f" >&2; exit 2; }
done
if [ -z "$bin" ]; then
    bin=target/release
    echo "remote.sh: building (cargo build --release; the first build takes minutes)"
    cargo build --release --bins -p tunnel -p recorder -p tui -p anthrob
fi

pids=()
stop() {
    for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
}
trap 'stop' EXIT
trap 'true' INT TERM

nice -n 10 "$bin"/tunnel remote --prefix "$prefix" --config "$tunnel" &
tun=$!
pids+=("$tun")
sleep 0.5
kill -0 "$tun" 2>/dev/null || { wait "$tun" || exit $?; }

if [ "$record" = 1 ]; then
    if [ -z "$out" ]; then
        mkdir -p results
        out="results/remote-$(date -u +%Y%m%d-%H%M%S)"
    fi
    mkdir -p "$out"
    nice -n 10 "$bin"/recorder --prefix "$prefix" --out "$out/run.mcap" --robot "$robot" &
    pids+=("$!")
    echo "remote.sh: recording into $out/run.mcap"
fi

if [ "$tui" = 1 ]; then
    "$bin"/anthrob-tui --prefix "$prefix" --robot "$robot" || true
else
    echo "remote.sh: the tunnel runs (Ctrl-C stops it)"
    wait "$tun" || true
fi
