#!/usr/bin/env bash
# The recorder's and the journal's cost on the 1 kHz cycle, in one run of the host: rounds of
# the real-time system (the full arm, the shipped deployment) with the journal off and no
# recorder (bare), with the journal and no recorder (off), with both (on), interleaved (bare off
# on bare off on ...), each printing the gateway's cycle latency (sensors published -> last
# command in) and deadline misses, then the medians of each arm and their ratios, and the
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
declare -a bare off on
for r in $(seq "$rounds"); do
    for arm in bare off on; do
        out="$dir/$r-$arm"
        mkdir -p "$out"
        rec=""
        if [ "$arm" = on ]; then
            nice -n 10 target/release/recorder --prefix "bench$r$arm" --out "$out/run.mcap" 2>"$out/rec.log" &
            rec=$!
            for _ in $(seq 100); do [ -f "$out/run.mcap" ] && break; sleep 0.1; done
        fi
        journal=on
        if [ "$arm" = bare ]; then journal=off; fi
        ANTHROB_JOURNAL=$journal target/release/supervisor --deployment deploy/anthrob.toml --out "$out" --no-table \
            --prefix "bench$r$arm" --cycles "$cycles" >"$out/sup.log" 2>&1
        if [ -n "$rec" ]; then wait "$rec" || true; fi
        read -r p50 p99 p999 max <<<"$(line "$out/sup.log")"
        extra=""
        if [ "$arm" = on ]; then
            bytes=$(stat -c %s "$out/run.mcap")
            extra="; recording $(awk -v b="$bytes" -v s="$seconds" 'BEGIN { printf "%.1f MB per minute", b / 1e6 * 60 / s }'); $(grep -o '[0-9]* cycles missing[^;]*' "$out/rec.log" || true)"
        fi
        echo "round $r $arm (journal $journal): p50 $p50 us, p99 $p99 us, p99.9 $p999 us, max $max us, $(misses "$out/sup.log") deadlines skipped$extra"
        case $arm in
            bare) bare+=("$p50 $p99 $p999 $max") ;;
            off) off+=("$p50 $p99 $p999 $max") ;;
            *) on+=("$p50 $p99 $p999 $max") ;;
        esac
    done
done
median() { sort -n | awk '{ a[NR] = $1 } END { print (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2 }'; }
for i in 1 2 3 4; do
    name=$(echo "p50 p99 p99.9 max" | cut -d' ' -f"$i")
    z=$(printf '%s\n' "${bare[@]}" | cut -d' ' -f"$i" | median)
    a=$(printf '%s\n' "${off[@]}" | cut -d' ' -f"$i" | median)
    b=$(printf '%s\n' "${on[@]}" | cut -d' ' -f"$i" | median)
    awk -v n="$name" -v z="$z" -v a="$a" -v b="$b" 'BEGIN { printf "median %s: bare %s us, journal %s us (%.2f x bare), journal and recorder %s us (%.2f x journal)\n", n, z, a, a / z, b, b / a }'
done
