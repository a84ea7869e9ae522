#!/usr/bin/env bash
# Runs the networks' parity tests on CPUs without AVX-512 (and without AVX2),
# under QEMU user-mode emulation, to show that run-time dispatch picks a path
# the CPU has and that the answers stay within the parity tolerances there.
# Not part of CI (emulation is slow); needs `qemu-user` (apt-get install qemu-user).
# Usage: tools/check_cpu_paths.sh [package …]   (default: tog-nn tog-resnet tog-clip)
#   SKIP=REGEX leaves out test binaries whose name matches (e.g. SKIP=whole_parity:
#   the whole-AffCorrs test takes many minutes emulated).
# CPU models (QEMU names): Haswell (AVX2 + FMA, no AVX-512), Nehalem (SSE4.2, no AVX).
set -euo pipefail
cd "$(dirname "$0")/.."
command -v qemu-x86_64 >/dev/null || { echo "needs qemu-x86_64: apt-get install qemu-user" >&2; exit 1; }
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target}"
PKGS=("$@")
[ ${#PKGS[@]} -gt 0 ] || PKGS=(tog-nn tog-resnet tog-clip)
pflags=()
for p in "${PKGS[@]}"; do pflags+=(-p "$p"); done
cargo build -q -p tog-nn --example simd_path
# Test executables only (examples are built too, but their profile has "test":false).
mapfile -t BINS < <(cargo test -q "${pflags[@]}" --no-run --message-format=json 2>/dev/null \
    | grep '"test":true' | grep -o '"executable":"[^"]*"' | sed 's/"executable":"//; s/"$//')
status=0
for cpu in Haswell Nehalem; do
    echo "== CPU model $cpu: $(qemu-x86_64 -cpu "$cpu" "$CARGO_TARGET_DIR/debug/examples/simd_path" 2>/dev/null)"
    for b in "${BINS[@]}"; do
        name=$(basename "$b")
        if [ -n "${SKIP:-}" ] && [[ "$name" =~ $SKIP ]]; then echo "   skip $name (SKIP)"; continue; fi
        start=$(date +%s)
        # QEMU warns about CPUID bits TCG cannot emulate; those lines are noise here.
        if out=$(qemu-x86_64 -cpu "$cpu" "$b" -q 2>&1 | grep -v "TCG doesn't support"; exit "${PIPESTATUS[0]}"); then
            echo "   ok   $name ($(( $(date +%s) - start )) s): $(echo "$out" | grep -E '^test result' | tr '\n' ' ')"
        else
            echo "   FAIL $name"; echo "$out" | tail -20; status=1
        fi
    done
done
exit $status
