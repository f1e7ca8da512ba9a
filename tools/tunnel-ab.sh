#!/usr/bin/env bash
# The cycle with and without the tunnel (BENCHMARKS.md "The tunnel's cost"): real-time runs of
# the full arm, alternated (without, with, without, with, ...) so that the host's noise falls
# on both; "with" runs the robot's tunnel (deploy/launch.sh --tunnel) and a remote tunnel on
# this host over loopback (so the remote side's CPU is on this host too: an upper bound).
# Prints the gateway's cycle latency of each run and the ratios with/without of each pair.
#
#   tools/tunnel-ab.sh [ROUNDS] [CYCLES]        (default 3 rounds of 20000 cycles)
#
# Needs the release binaries (cargo build --release; deploy/launch.sh builds them).
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
cycles=${2:-20000}
bin=target/release
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
sed -e 's#^connect = .*#connect = ["tls/127.0.0.1:18447"]#' \
    -e 's#^listen = .*#listen = ["tls/127.0.0.1:18447"]#' deploy/tunnel.toml >"$work/tunnel.toml"
"$bin"/tunnel certs --config "$work/tunnel.toml" >/dev/null
figures() {
    python3 - "$1" <<'PY'
import json, sys
r = json.load(open(sys.argv[1] + "/processes.json"))
g = [p for p in r["processes"] if p["name"] == "can-gateway"][0]
print(g["latency_p50_us"], g["latency_p99_us"], g["latency_p999_us"], g["latency_max_us"], g["deadline_misses"])
PY
}
echo "round  run      p50 us  p99 us  p99.9 us  max us  misses"
for round in $(seq "$rounds"); do
    declare -A f
    for v in without with; do
        extra=()
        remote=""
        if [ "$v" = with ]; then
            "$bin"/tunnel remote --prefix "abr$round" --config "$work/tunnel.toml" >"$work/remote.log" 2>&1 &
            remote=$!
            extra=(--tunnel "$work/tunnel.toml")
        fi
        deploy/launch.sh --bin-dir "$bin" --prefix "ab$round$v" --cycles "$cycles" --no-record \
            --out "$work/$round-$v" "${extra[@]}" >"$work/$round-$v.log" 2>&1
        if [ -n "$remote" ]; then kill -INT "$remote"; wait "$remote" || true; fi
        f[$v]=$(figures "$work/$round-$v")
        read -r p50 p99 p999 max misses <<<"${f[$v]}"
        printf "%5s  %-7s  %6.0f  %6.0f  %8.0f  %6.0f  %6s\n" "$round" "$v" "$p50" "$p99" "$p999" "$max" "$misses"
    done
    read -r a50 a99 _ <<<"${f[without]}"
    read -r b50 b99 _ <<<"${f[with]}"
    python3 -c "print(f'{\"\":5}  with/without  p50 {$b50/$a50:.2f}x  p99 {$b99/$a99:.2f}x')"
done
