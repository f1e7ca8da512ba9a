#!/usr/bin/env bash
# After the whole test command: no process that a test started is still running. Lists every
# process whose program or command line lies in this checkout's target directory (the system's
# processes, the dashboard, the tmux servers the dashboard tests start with sockets there) and
# exits 1 if there is one. Run from the workspace root: tests/leftover-processes.sh
set -uo pipefail
target="$(cd "$(dirname "$0")/.." && pwd)/target"
left=0
for dir in /proc/[0-9]*; do
    pid="${dir#/proc/}"
    [ "$pid" = "$$" ] && continue
    exe="$(readlink "$dir/exe" 2>/dev/null || true)"
    args="$(tr '\0' ' ' 2>/dev/null <"$dir/cmdline" || true)"
    [ -z "$args" ] && continue
    case "$exe $args" in
        *"$target/"*)
            # the build's own tools (cargo, rustc) are not a test's
            case "$exe" in */cargo|*/rustc) continue ;; esac
            echo "still running after the tests: pid $pid: $args"
            left=1
            ;;
    esac
done
if [ "$left" = 0 ]; then
    echo "no process of the tests is still running"
fi
exit "$left"
