#!/usr/bin/env bash
# Benchmark (not a test): `tog serve` vs one `tog predict` process per
# request, same binary, same framework flags, same scene image, alternating
# pair by pair after a warm-up of each side.
#   served: the load (process start → "loaded in" on stderr), then the first
#   request (a new scene; the served side's warm-up); each pair is one
#   request on a new scene (an image without a cached scene: a new frame's
#   work) and one `tog predict` process (start → exit: it loads the networks
#   again), ratio served / predict; then CACHED queries on the last scene by
#   scene_id (no scene work, served only). Peak RSS: the server's VmHWM at
#   the end, the largest of the predict processes' (/usr/bin/time -v).
# Usage (repo root): tools/bench/serve_vs_predict.sh [PAIRS] [CACHED] [-- FRAMEWORK_FLAGS...]
#   PAIRS default 5, CACHED default 3; FRAMEWORK_FLAGS default the committed
#   demo's (--kb examples/demo/kb --segments examples/demo/segments
#   --recognizer mean-colour), e.g. for SAM + CLIP:
#   tools/bench/serve_vs_predict.sh 5 3 -- --kb KB --sam-checkpoint S --weights-dir W ...
# TOG_BIN: the binary to time (default $CARGO_TARGET_DIR/release/tog, built
# here; CARGO_TARGET_DIR default target/). The scene is
# examples/demo/scene.png and the question hammer_01:handover unless IMAGE /
# OBJECT / TASK say otherwise.
set -euo pipefail
cd "$(dirname "$0")/../.."
PAIRS=5 CACHED=3
if [[ "${1:-}" =~ ^[0-9]+$ ]]; then PAIRS=$1; shift; fi
if [[ "${1:-}" =~ ^[0-9]+$ ]]; then CACHED=$1; shift; fi
if [ "${1:-}" = -- ]; then shift; fi
[ $# -gt 0 ] || set -- --kb examples/demo/kb --segments examples/demo/segments --recognizer mean-colour
IMAGE=${IMAGE:-examples/demo/scene.png} OBJECT=${OBJECT:-hammer_01} TASK=${TASK:-handover}
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
if [ -z "${TOG_BIN:-}" ]; then
    cargo build --release -q --bin tog
    TOG_BIN="$CARGO_TARGET_DIR/release/tog"
fi
[ "$PAIRS" -ge 5 ] || echo "note: $PAIRS pairs; the issue's standard is at least 5" >&2
now() { date +%s.%N; }
secs() { echo "$2 - $1" | bc -l | xargs printf '%.3f'; }
load() { cut -d' ' -f1-3 /proc/loadavg; }
stats() { # numbers on stdin → "median (min–max)"
    sort -g | awk '{v[NR] = $1} END {m = NR % 2 ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2;
        printf "%.3f (%.3f–%.3f)", m, v[1], v[NR]}'
}
log=$(mktemp) tlog=$(mktemp) served=$(mktemp) predicted=$(mktemp) ratios=$(mktemp) cached=$(mktemp)
trap 'rm -f "$log" "$tlog" "$served" "$predicted" "$ratios" "$cached"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //') ($(nproc) cores); load average at start: $(load)"

t0=$(now)
coproc SERVE { exec "$TOG_BIN" serve "$@" 2>"$log"; }
pid=$SERVE_PID
until grep -q "loaded in" "$log"; do sleep 0.05; kill -0 "$pid" 2>/dev/null || { cat "$log"; exit 1; }; done
t_loaded=$(now)
echo "SIMD kernels: $(sed -n 's/.*(SIMD kernels: \([^)]*\)).*/\1/p' "$log" | head -1)"
ask() { # JSON → prints the request's wall seconds
    local t; t=$(now)
    echo "$1" >&"${SERVE[1]}"
    local line; read -r line <&"${SERVE[0]}"
    case "$line" in *'"error"'*) echo "error response: $line" >&2; exit 1 ;; esac
    secs "$t" "$(now)"
}
predict() { # prints the process's wall seconds; its peak RSS (KiB) goes to $tlog
    local t; t=$(now)
    /usr/bin/time -v "$TOG_BIN" predict --image "$IMAGE" --query "$OBJECT:$TASK" "$@" >/dev/null 2>"$tlog"
    secs "$t" "$(now)"
}
rss_of() { grep "Maximum resident" "$tlog" | awk '{print $6}'; }
q="[{\"object\": \"$OBJECT\", \"task\": \"$TASK\"}]"
first=$(ask "{\"scene_id\": \"s0\", \"image\": \"$IMAGE\", \"queries\": $q}")
echo "served: load $(secs "$t0" "$t_loaded") s, first request $first s (start to first answer $(secs "$t0" "$(now)") s)"
echo "predict: warm-up process $(predict "$@") s"
peak=$(rss_of)
for i in $(seq 1 "$PAIRS"); do
    s=$(ask "{\"scene_id\": \"s$i\", \"image\": \"$IMAGE\", \"queries\": $q}")
    p=$(predict "$@")
    r=$(rss_of); [ "$r" -gt "$peak" ] && peak=$r
    echo "$s" >>"$served"; echo "$p" >>"$predicted"; echo "$s / $p" | bc -l >>"$ratios"
    echo "pair $i: served new scene $s s, predict process $p s, load $(load)"
done
for i in $(seq 1 "$CACHED"); do
    ask "{\"scene_id\": \"s$PAIRS\", \"queries\": $q}" >>"$cached"
done
hwm=$(grep VmHWM /proc/$pid/status | awk '{print $2}')
exec {SERVE[1]}>&-
wait "$pid" || true
echo
echo "| served request, new scene (s) | tog predict process (s) | served / predict, per pair | served query, cached scene (s) | peak RSS served / predict | load |"
echo "| --- | --- | --- | --- | --- | --- |"
echo "| $(stats <"$served") | $(stats <"$predicted") | $(stats <"$ratios") | $( [ "$CACHED" -gt 0 ] && stats <"$cached") | $(( hwm / 1024 )) / $(( peak / 1024 )) MiB | $(load) |"
echo "median (min–max) over $PAIRS pairs after one warm-up each (< 1: serving is faster); $CACHED cached queries; load average at end: $(load)"
