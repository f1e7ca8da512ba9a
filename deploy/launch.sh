#!/usr/bin/env bash
# Runs the Anthrob system: builds what is missing, starts the supervisor on the deployment file
# (sim, can-gateway, planner, observer, controller, one muscle node per muscle), runs the
# trajectory with the chosen controller, stops everything, and prints the run's result row and
# per-process cycle statistics. The results folder gets run.mcap (the recording: every message
# of the run, open it in Foxglove or PlotJuggler), results.json, processes.json and the
# report's plots. Ctrl-C stops the run cleanly (the partial run is still reported).
#
#   deploy/launch.sh [--robot FILE] [--model FILE] [--controller cfc|dsc|ad-jf|ad-mf|ad-jfmf]
#                    [--mode realtime|lockstep] [--cycles N] [--bus emulated|socketcan:IFACE]
#                    [--deployment FILE] [--prefix P] [--out DIR] [--tui] [--no-record]
#                    [--bin-dir DIR] [--allow-infeasible] [--tunnel FILE]
#
# --bin-dir DIR: the binaries already built there (a machine without cargo); nothing is built.
#
# --allow-infeasible: run a trajectory the robot cannot follow (the supervisor refuses one that
# needs more torque than the muscles can make; `anthrob validate TRAJECTORY --robot ROBOT`).
#
# --no-record: no recorder (by default one records the run into run.mcap, niced, off the
# 1 kHz path; in lockstep the cycles wait for it, in real time nothing does).
#
# --tunnel FILE: the tunnel to remote hosts (deploy/tunnel.toml: whom it connects to, what
# leaves the robot's host, which requests may come back); on a remote host,
# deploy/remote.sh runs the dashboard and a recorder through it. Niced, off the 1 kHz path,
# no process of the system: the run goes on if it fails.
#
# --tui: the terminal dashboard (anthrob-tui) in the foreground, the processes' output in
# /tmp/anthrob-PREFIX.log; quitting the dashboard (q) stops the system.
#
# Defaults: deploy/anthrob.toml (full arm, ad-jfmf, real time, emulated bus, the paper's
# trajectory), results in a new folder results/<UTC date>-<time>-<controller>/ (results/latest
# links to it); an --out that holds an earlier run is refused. It works from any directory:
# the files given are taken from where it is called, the defaults from the repository.
#
# Exit status: the supervisor's (0 done; 1 the run failed; 2 bad input; 130 interrupted).
set -euo pipefail
# the paths a user gives are theirs (relative to where they are); the defaults are the
# repository's, where the script works from
here=$PWD
mine() { case "$1" in /*) printf '%s' "$1" ;; *) printf '%s' "$here/$1" ;; esac; }
cd "$(dirname "$0")/.."

deployment=deploy/anthrob.toml
robot=""
model=""
out=""
sup_args=()
controller=""
# the user's own system by default (as every process's --prefix): anthrob for root,
# anthrob-<uid> for anyone else
if [ "$(id -u)" = 0 ]; then prefix=anthrob; else prefix="anthrob-$(id -u)"; fi
mode=realtime
tui=0
record=1
bin=""
tunnel=""
while [ $# -gt 0 ]; do
    case "$1" in
        -h|--help|--tui|--no-record|--allow-infeasible) ;;
        *) [ $# -ge 2 ] || { echo "launch.sh: \`$1\` needs a value (see --help)" >&2; exit 2; } ;;
    esac
    case "$1" in
        --robot) robot=$(mine "$2"); shift 2 ;;
        --model) model=$(mine "$2"); shift 2 ;;
        --controller) controller=$2; sup_args+=(--controller "$2"); shift 2 ;;
        --prefix) prefix=$2; sup_args+=("$1" "$2"); shift 2 ;;
        --mode) mode=$2; sup_args+=("$1" "$2"); shift 2 ;;
        --cycles|--bus) sup_args+=("$1" "$2"); shift 2 ;;
        --tui) tui=1; shift ;;
        --allow-infeasible) sup_args+=("$1"); shift ;;
        --no-record) record=0; shift ;;
        --deployment) deployment=$(mine "$2"); shift 2 ;;
        --out) out=$(mine "$2"); shift 2 ;;
        --bin-dir) bin=$(mine "$2"); shift 2 ;;
        --tunnel) tunnel=$(mine "$2"); shift 2 ;;
        -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
        *) echo "launch.sh: unknown argument \`$1\` (see --help)" >&2; exit 2 ;;
    esac
done
if [ -n "$robot" ]; then
    sup_args+=(--robot "$robot")
    # the model learnt for this robot, unless one is given
    [ -n "$model" ] || model="deploy/models/$(basename "${robot%.toml}").json"
fi
[ -n "$model" ] && sup_args+=(--model "$model")
for f in "$deployment" ${robot:+"$robot"} ${model:+"$model"} ${tunnel:+"$tunnel"}; do
    [ -f "$f" ] || { echo "launch.sh: no such file: $f" >&2; exit 2; }
done
if [ -z "$out" ]; then
    # each run its own folder (made here, exclusively: two runs in the same second get two),
    # results/latest a link to the newest
    mkdir -p results
    # named by its controller: the one asked for, else the deployment's
    named=${controller:-$(sed -n 's/^controller *= *"\([a-z-]*\)".*/\1/p' "$deployment" | head -n 1)}
    base="results/$(date -u +%Y%m%d-%H%M%S)-${named:-default}"
    out=$base
    n=2
    until mkdir "$out" 2>/dev/null; do out="$base-$n"; n=$((n + 1)); done
    # (a results/latest of an earlier version that is a real folder is left alone)
    if [ -L results/latest ] || [ ! -e results/latest ]; then
        ln -sfn "$(basename "$out")" results/latest
    fi
fi

if [ -z "$bin" ]; then
    bin=target/release
    echo "launch.sh: building (cargo build --release; the first build takes minutes: 7 on 2 cores)"
    # every binary the README names, the dashboard's too; the tunnel (Zenoh, TLS: the heaviest
    # part of a first build) only for a run that leaves the host
    packages=(-p supervisor -p sim -p can-gateway -p planner -p observer -p controller
        -p muscle-node -p anthrob -p anthrob-fault -p recorder -p tui)
    if [ -n "$tunnel" ]; then packages+=(-p tunnel); fi
    cargo build --release --bins "${packages[@]}"
else
    echo "launch.sh: the binaries of $bin (nothing built)"
    sup_args+=(--bin-dir "$bin")
fi

# the recorder listens before the system starts (it makes its file once it does)
rec=""
if [ "$record" = 1 ]; then
    nice -n 10 "$bin"/recorder --prefix "$prefix" --out "$out/run.mcap" --mode "$mode" \
        --robot "${robot:-deploy/robots/anthrob.toml}" &
    rec=$!
    for _ in $(seq 100); do
        [ -f "$out/run.mcap" ] || ! kill -0 "$rec" 2>/dev/null && break
        sleep 0.1
    done
    if ! kill -0 "$rec" 2>/dev/null; then
        echo "launch.sh: the recorder did not start: the run goes on unrecorded" >&2
        rec=""
    fi
fi

# the tunnel to remote hosts, before the system (a remote dashboard sees it start)
tun=""
if [ -n "$tunnel" ]; then
    nice -n 10 "$bin"/tunnel robot --prefix "$prefix" --config "$tunnel" &
    tun=$!
    sleep 0.5
    if ! kill -0 "$tun" 2>/dev/null; then
        wait "$tun" || { echo "launch.sh: the tunnel did not start (see above)" >&2; exit 2; }
    fi
fi

# Ctrl-C reaches the supervisor (which stops the processes in order); this script then reports
trap 'true' INT TERM
status=0
if [ "$tui" = 1 ]; then
    log="/tmp/anthrob-$prefix.log"
    echo "launch.sh: the processes' output goes to $log"
    "$bin"/supervisor --deployment "$deployment" --out "$out" --no-table "${sup_args[@]}" \
        >"$log" 2>&1 &
    sup=$!
    "$bin"/anthrob-tui --prefix "$prefix" --robot "${robot:-deploy/robots/anthrob.toml}" || true
    # the dashboard quit: stop the system (if the run is not over already)
    kill -INT "$sup" 2>/dev/null || true
    wait "$sup" || status=$?
else
    "$bin"/supervisor --deployment "$deployment" --out "$out" --no-table "${sup_args[@]}" || status=$?
fi
# the recorder ends on its own once the run is done (or its supervisor gone)
if [ -n "$rec" ]; then
    for _ in $(seq 100); do kill -0 "$rec" 2>/dev/null || break; sleep 0.1; done
    kill -INT "$rec" 2>/dev/null || true
    wait "$rec" || echo "launch.sh: the recorder failed (see above); the run itself is not affected" >&2
fi
if [ -n "$tun" ]; then
    kill -INT "$tun" 2>/dev/null || true
    wait "$tun" || true
fi
trap - INT TERM
if [ -f "$out/run.mcap" ] && [ -f "$out/processes.json" ]; then
    "$bin"/anthrob report "$out"
elif [ -f "$out/processes.json" ]; then
    echo "launch.sh: no recording (--no-record): no report; the processes' figures are in $out/processes.json"
fi
if [ -f "$out/run.mcap" ]; then
    echo "launch.sh: the recording: $out/run.mcap (would the cores do the same again? $bin/anthrob replay $out)"
fi
exit "$status"
