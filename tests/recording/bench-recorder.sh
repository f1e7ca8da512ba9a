#!/usr/bin/env bash
# The recorder's cost on the 1 kHz cycle, A/B in one run of the host: rounds of the real-time
# system (the full arm, the shipped deployment) without and with the recorder, interleaved
# (off on off on ...), each printing the gateway's cycle latency (sensors published -> last
# command in) and deadline misses, then the medians of each arm and their ratio, and the
# recording's size per minute.
#
#   tests/recording/bench-recorder.sh [ROUNDS] [SECONDS]     (after cargo build --release --bins)
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds=${1:-3}
seconds=${2:-10}
cycles=$((seconds * 1000))
dir=$(mktemp -d /tmp/anthrob-bench-rec.XXXXXX)
trap 'rm -rf "$dir"' EXIT
line() { grep -o 'cycle latency sensors -> last command p50 [0-9]* us, p99 [0-9]* us, p99.9 [0-9]* us, max [0-9]* us' "$1" | sed -E 's/.*p50 ([0-9]+) us, p99 ([0-9]+) us, p99.9 ([0-9]+) us, max ([0-9]+) us/\1 \2 \3 \4/'; }
misses() { grep -o '[0-9]* deadlines skipped' "$1" | grep -o '^[0-9]*' || echo 0; }
declare -a off on
for r in $(seq "$rounds"); do
    for arm in off on; do
        out="$dir/$r-$arm"
        mkdir -p "$out"
        rec=""
        if [ "$arm" = on ]; then
            nice -n 10 target/release/recorder --prefix "bench$r$arm" --out "$out/run.mcap" 2>"$out/rec.log" &
            rec=$!
            for _ in $(seq 100); do [ -f "$out/run.mcap" ] && break; sleep 0.1; done
        fi
        target/release/supervisor --deployment deploy/anthrob.toml --out "$out" --no-table \
            --prefix "bench$r$arm" --cycles "$cycles" >"$out/sup.log" 2>&1
        if [ -n "$rec" ]; then wait "$rec" || true; fi
        read -r p50 p99 p999 max <<<"$(line "$out/sup.log")"
        extra=""
        if [ "$arm" = on ]; then
            bytes=$(stat -c %s "$out/run.mcap")
            extra="; recording $(awk -v b="$bytes" -v s="$seconds" 'BEGIN { printf "%.1f MB per minute", b / 1e6 * 60 / s }'); $(grep -o '[0-9]* cycles missing[^;]*' "$out/rec.log" || true)"
        fi
        echo "round $r recorder $arm: p50 $p50 us, p99 $p99 us, p99.9 $p999 us, max $max us, $(misses "$out/sup.log") deadlines skipped$extra"
        if [ "$arm" = off ]; then off+=("$p50 $p99 $p999 $max"); else on+=("$p50 $p99 $p999 $max"); fi
    done
done
median() { sort -n | awk '{ a[NR] = $1 } END { print (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2 }'; }
for i in 1 2 3 4; do
    name=$(echo "p50 p99 p99.9 max" | cut -d' ' -f"$i")
    a=$(printf '%s\n' "${off[@]}" | cut -d' ' -f"$i" | median)
    b=$(printf '%s\n' "${on[@]}" | cut -d' ' -f"$i" | median)
    awk -v n="$name" -v a="$a" -v b="$b" 'BEGIN { printf "median %s: without %s us, with %s us, ratio %.2f\n", n, a, b, b / a }'
done
