#!/usr/bin/env bash
# Checks the static aarch64 `tog` (tools/build_static.sh --target aarch64)
# against the native x86-64 one, under qemu-aarch64 user-mode emulation (not
# on Arm hardware):
#  1. `file` says it is a statically linked ARM aarch64 executable;
#  2. each case of tools/static_cases.sh (the demo, tiny SAM + CLIP, and the
#     three frameworks on tiny checkpoints of all seven networks) prints the
#     same records as the native binary, wall times removed: byte for byte, or,
#     where f32 rounding order differs between the two instruction sets (the
#     GEMM kernels of the `gemm` crate block and accumulate differently on
#     NEON), equal in every field except recognition scores within the encoder
#     parity tier (1e-4 abs + 1e-3 rel) and, for Standard-TOG, the task-region
#     area (Mask R-CNN's pasted masks: tier IoU ≥ 0.99, so within 1%). Which
#     held is printed per case.
# Part of CI (.ci/run). Needs qemu-aarch64 (qemu-user) and jq; fails, never skips.
# Usage: tools/check_static_aarch64.sh AARCH64_BINARY NATIVE_BINARY
#   (TOG_STATIC_CASES="demo os-tog" runs only those cases)
set -euo pipefail
cd "$(dirname "$0")/.."
A64="${1:-dist/aarch64/tog}"
NATIVE="${2:-dist/tog}"
for b in "$A64" "$NATIVE"; do
    [ -x "$b" ] || { echo "error: no executable $b; build it with tools/build_static.sh [--target aarch64]" >&2; exit 1; }
done
. tools/static_cases.sh
need_tools qemu-aarch64 "the aarch64 check"
need_static "$A64" "*ARM aarch64" "static aarch64"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
status=0
for case in ${TOG_STATIC_CASES:-demo nets binary-tog os-tog standard-tog}; do
    case_args "$case" "$tmp"
    # Mask R-CNN's masks (Standard-TOG's task region) are in their tier at IoU ≥ 0.99.
    if [ "$case" = standard-tog ]; then
        area_tol=0.01 what="recognition scores and the task-region area"
    else
        area_tol=0 what="recognition scores"
    fi
    "$NATIVE" --threads 2 "${ARGS[@]}" 2>/dev/null | untimed > "$tmp/$case.native"
    [ -s "$tmp/$case.native" ] || { echo "FAIL $case: no output natively" >&2; exit 1; }
    start=$(date +%s)
    if ! qemu-aarch64 "$A64" --threads 2 "${ARGS[@]}" 2>"$tmp/$case.err" | untimed > "$tmp/$case.a64"; then
        echo "FAIL $case under qemu-aarch64: exit status" >&2; cat "$tmp/$case.err" >&2; status=1; continue
    fi
    took=$(( $(date +%s) - start ))
    n=$(wc -l < "$tmp/$case.a64")
    if cmp -s "$tmp/$case.native" "$tmp/$case.a64"; then
        echo "ok   $case under qemu-aarch64: $n records byte-identical to the native x86-64 run (${took} s)"
    elif d=$(within_tier "$tmp/$case.native" "$tmp/$case.a64" "$area_tol"); then
        echo "ok   $case under qemu-aarch64: $n records equal to the native x86-64 run except $what, $d (parity tiers; ${took} s)"
    else
        echo "FAIL $case under qemu-aarch64 differs from the native x86-64 run:" >&2
        diff <(tr ',' '\n' < "$tmp/$case.native") <(tr ',' '\n' < "$tmp/$case.a64") | head -20 >&2
        status=1
    fi
done
exit $status
