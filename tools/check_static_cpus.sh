#!/usr/bin/env bash
# Checks the static binary a robot PC gets (tools/build_static.sh):
#  1. it is statically linked (`file`, `ldd`);
#  2. under QEMU user-mode emulation of an AVX2 CPU without AVX-512
#     (`-cpu Haswell`) and of a CPU without AVX/AVX2 (`-cpu Nehalem`) it runs
#     the demo query (no network) and a query whose stages run real networks
#     (the tiny SAM and CLIP test checkpoints), and prints the same records
#     as the native run, the wall times (`timings`) removed: the demo byte for
#     byte; the networks' records byte for byte, or — where the SIMD path
#     changes f32 rounding, as CLIP's on a CPU without AVX2 — equal in every
#     field except the recognition scores (with the chosen one's `score`
#     and its `margin`), which must agree within the
#     encoder parity tier (1e-4 abs + 1e-3 rel; the chosen segment, masks
#     and grasp stay exact).
# Part of CI (.ci/run). Needs `qemu-x86_64` (Debian/Ubuntu: apt-get install qemu-user)
# and `jq`; without them this fails, it does not skip.
# Usage: tools/check_static_cpus.sh [BINARY]     (default: dist/tog)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${1:-dist/tog}"
[ -x "$BIN" ] || { echo "error: no executable $BIN; build it with tools/build_static.sh" >&2; exit 1; }
# The cases, `untimed`, `within_tier` and the tool checks.
. tools/static_cases.sh
need_tools qemu-x86_64 "the CPU-model check"
need_static "$BIN" "" "static"
if ldd "$BIN" 2>&1 | grep -q "=>"; then
    echo "FAIL ldd lists shared libraries:" >&2; ldd "$BIN" >&2; exit 1
fi
echo "ok   ldd: $(ldd "$BIN" 2>&1 | head -1 | sed 's/^[[:space:]]*//')"

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
status=0
for case in demo nets; do
    case_args "$case" "$tmp"
    args=("${ARGS[@]}")
    "$BIN" --threads 2 "${args[@]}" | untimed > "$tmp/$case.native"
    [ -s "$tmp/$case.native" ] || { echo "FAIL $case: no output natively" >&2; exit 1; }
    for cpu in Haswell Nehalem; do
        start=$(date +%s)
        # QEMU warns about CPUID bits TCG cannot emulate; those lines are noise.
        if ! qemu-x86_64 -cpu "$cpu" "$BIN" --threads 2 "${args[@]}" 2> >(grep -v "TCG doesn't support" >&2) \
                | untimed > "$tmp/$case.$cpu"; then
            echo "FAIL $case under -cpu $cpu: exit status" >&2; status=1; continue
        fi
        took=$(( $(date +%s) - start ))
        if cmp -s "$tmp/$case.native" "$tmp/$case.$cpu"; then
            echo "ok   $case under -cpu $cpu: $(wc -l < "$tmp/$case.$cpu") records bit-identical to the native run (${took} s)"
        elif [ "$case" = nets ] && d=$(within_tier "$tmp/$case.native" "$tmp/$case.$cpu"); then
            echo "ok   $case under -cpu $cpu: $(wc -l < "$tmp/$case.$cpu") records equal to the native run except recognition scores, $d (parity tier; ${took} s)"
        else
            echo "FAIL $case under -cpu $cpu differs from the native run:" >&2
            diff <(tr ',' '\n' < "$tmp/$case.native") <(tr ',' '\n' < "$tmp/$case.$cpu") | head -20 >&2
            status=1
        fi
    done
done
exit $status
