#!/usr/bin/env bash
# How long a SIGTERM takes to end a run: starts `aod run` on the oracle cell (a run that would
# go on for 100 000 steps), waits until it reports step 3 on its progress line, sends SIGTERM
# (or --signal) to it and measures, from the kill, until every stage process has exited
# (gone, or a zombie not reaped yet) and until `aod run` itself has. Repeats it and prints one JSON object.
#
#   scripts/stop-latency.sh [--exe target/debug/aod] [--runs 20] [--in-process]
#                           [--config config/mock-oracle.toml] [--signal TERM]
#
# --signal KILL kills the supervisor instead: then the stages stop by themselves once they see
# it gone (each polls its parent every 250 ms), which is what "stages gone" measures.
# Stage processes (default): the supervisor's children, found once the run steps. With
# --in-process the stages are threads of `aod run`, so only its own exit is measured.
# Every run has its own iceoryx2 domain (AOD_IPC_ROOT/AOD_IPC_PREFIX) under a temp dir.
# The clock is polled every millisecond with bash builtins only (no process started while
# measuring, so the poll does not compete with the stopping stages for the CPUs).
set -euo pipefail
cd "$(dirname "$0")/.."

exe=target/debug/aod
runs=20
mode=processes
config=config/mock-oracle.toml
sig=TERM
while (($#)); do
    case "$1" in
        --exe) exe=$2; shift 2 ;;
        --runs) runs=$2; shift 2 ;;
        --in-process) mode=in-process; shift ;;
        --config) config=$2; shift 2 ;;
        --signal) sig=$2; shift 2 ;;
        *) echo "stop-latency.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
[[ -x $exe ]] || { echo "stop-latency.sh: $exe is not an executable" >&2; exit 2; }
[[ -f $config ]] || { echo "stop-latency.sh: no config $config" >&2; exit 2; }

tmp=$(mktemp -d)
pid=
cleanup() {
    if [[ -n $pid ]]; then kill -KILL "$pid" 2>/dev/null || true; fi
    rm -rf "$tmp"
    # What a killed supervisor's domains left (a SIGTERMed run leaves nothing).
    rm -f /dev/shm/stop$$x*
}
trap cleanup EXIT

# The config, with its scenario made absolute and the run made long: it must still be
# stepping when the signal comes.
dir=$(cd "$(dirname "$config")" && pwd)
scenario=$(sed -n 's/^scenario *= *"\(.*\)"/\1/p' "$config")
heartbeat_ms=$(sed -n 's/^heartbeat_ms *= *\([0-9]*\).*/\1/p' "$config")
sed -e "s|^scenario *=.*|scenario = \"$dir/$scenario\"|" \
    -e 's|^max_steps *=.*|max_steps = 100000\nstop_at_target = false|' \
    "$config" >"$tmp/run.toml"

# A sleep of about 1 ms without starting a process: `read` on a pipe nobody writes to.
exec {nap}<> <(:)
nap() { read -r -t 0.001 -u "$nap" || true; }

# Whether process $1 has exited: no /proc entry, or a zombie.
gone() {
    local stat
    [[ -r /proc/$1/stat ]] || return 0
    { read -r stat </proc/"$1"/stat; } 2>/dev/null || return 0
    stat=${stat##*) }
    [[ ${stat:0:1} == Z ]]
}

now_us() { echo $((${EPOCHREALTIME/./})); }

stages_ms=()
exit_ms=()
codes=()
for ((i = 0; i < runs; i++)); do
    log="$tmp/run-$i.log"
    flag=()
    [[ $mode == in-process ]] && flag=(--in-process)
    AOD_IPC_ROOT="$tmp/iox-$i/" AOD_IPC_PREFIX="stop$$x${i}_" TMPDIR="$tmp" \
        "$exe" run --config "$tmp/run.toml" "${flag[@]}" >/dev/null 2>"$log" &
    pid=$!
    # Stepping: the progress line of step 3 (a watchdog of 120 s on the way there).
    for ((w = 0; ; w++)); do
        grep -q 'step   3 ' "$log" 2>/dev/null && break
        if ((w > 12000)) || gone "$pid"; then
            echo "stop-latency.sh: run $i never reached step 3:" >&2
            cat "$log" >&2
            exit 1
        fi
        read -r -t 0.01 -u "$nap" || true
    done
    stages=()
    if [[ $mode == processes ]]; then
        read -r -a stages <<<"$(pgrep -P "$pid" | tr '\n' ' ')"
        if ((${#stages[@]} != 5)); then
            echo "stop-latency.sh: run $i has ${#stages[@]} stage processes, not 5" >&2
            exit 1
        fi
    fi
    t0=$(now_us)
    kill -"$sig" "$pid"
    t_stages=
    t_exit=
    while [[ -z $t_exit || -z $t_stages ]]; do
        if [[ -z $t_stages ]]; then
            all=1
            for p in "${stages[@]}"; do gone "$p" || { all=; break; }; done
            [[ -n $all ]] && t_stages=$(now_us)
        fi
        [[ -z $t_exit ]] && gone "$pid" && t_exit=$(now_us)
        [[ -n $t_exit && -n $t_stages ]] && break
        if (($(now_us) - t0 > 60000000)); then
            echo "stop-latency.sh: run $i still running 60 s after SIG$sig" >&2
            exit 1
        fi
        nap
    done
    code=0
    wait "$pid" || code=$?
    pid=
    stages_ms+=("$(((t_stages - t0) / 1000)).$(printf '%03d' $(((t_stages - t0) % 1000)))")
    exit_ms+=("$(((t_exit - t0) / 1000)).$(printf '%03d' $(((t_exit - t0) % 1000)))")
    codes+=("$code")
    if [[ $mode == processes ]]; then
        echo "run $i: stages gone after ${stages_ms[-1]} ms, exit after ${exit_ms[-1]} ms (status $code)" >&2
    else
        echo "run $i: exit after ${exit_ms[-1]} ms (status $code)" >&2
    fi
done

# median, p90 (nearest rank) and max of the numbers on stdin, as a JSON object.
stats() {
    sort -g | awk '{ v[NR] = $1 } END {
        p50 = v[int((NR + 1) / 2)]; r = int(0.9 * NR + 0.999999); p90 = v[r < 1 ? 1 : r];
        printf "{\"median\": %s, \"p90\": %s, \"max\": %s}", p50, p90, v[NR] }'
}
json_list() { local IFS=,; echo "[$*]"; }

printf '{"exe": "%s", "mode": "%s", "signal": "%s", "config": "%s", "heartbeat_ms": %s, "runs": %d,\n' \
    "$exe" "$mode" "$sig" "$config" "${heartbeat_ms:-200}" "$runs"
if [[ $mode == processes ]]; then
    printf ' "stages_gone_ms": %s,\n' "$(printf '%s\n' "${stages_ms[@]}" | stats)"
fi
printf ' "exit_ms": %s,\n' "$(printf '%s\n' "${exit_ms[@]}" | stats)"
printf ' "exit_status": %s,\n' "$(json_list "${codes[@]}")"
if [[ $mode == processes ]]; then
    printf ' "stages_gone_ms_each": %s,\n' "$(json_list "${stages_ms[@]}")"
fi
printf ' "exit_ms_each": %s}\n' "$(json_list "${exit_ms[@]}")"
