#!/usr/bin/env bash
# Builds the static `tog` for Linux robot PCs: one file, no shared libraries
# (glibc static-pie via -C target-feature=+crt-static), TLS for
# `tog weights pull` through rustls (no OpenSSL). The binary is stripped;
# its debug info is kept beside it (tog.debug, linked by .gnu_debuglink, so
# gdb and perf find it when both files are in one directory).
#
# Usage: tools/build_static.sh [--target x86_64|aarch64] [OUT_DIR]
#   x86_64 (the default) uses the rustup toolchain; OUT_DIR defaults to dist/.
#   aarch64 (Jetson, Raspberry Pi 4/5, Arm servers) cross-builds with Debian's
#   packaged Rust and GNU cross linker through tools/cross_aarch64.sh (which
#   installs them when it can, or names the packages); OUT_DIR defaults to
#   dist/aarch64/.
#   CARGO_TARGET_DIR defaults to target/static (x86_64) or
#   target/static-aarch64 (aarch64) in the clone: other RUSTFLAGS would
#   invalidate a normal build's cache.
# `--target` is explicit so that the static flag reaches only the binary,
# not build scripts and proc macros (which must stay dynamic).
set -euo pipefail
cd "$(dirname "$0")/.."
ARCH=x86_64
if [ "${1:-}" = --target ]; then
    ARCH="${2:-}"
    shift 2 || { echo "error: --target needs x86_64 or aarch64" >&2; exit 2; }
fi
case "$ARCH" in
    x86_64)
        OUT="${1:-dist}"
        TARGET=x86_64-unknown-linux-gnu
        OBJCOPY=objcopy
        export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/static}"
        RUSTFLAGS="-C target-feature=+crt-static ${RUSTFLAGS:-}" \
            cargo build --release --locked --target "$TARGET" --bin tog
        ;;
    aarch64)
        OUT="${1:-dist/aarch64}"
        TARGET=aarch64-unknown-linux-gnu
        OBJCOPY=aarch64-linux-gnu-objcopy
        export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/static-aarch64}"
        RUSTFLAGS="-C target-feature=+crt-static ${RUSTFLAGS:-}" \
            tools/cross_aarch64.sh build --release --locked --bin tog
        ;;
    *)
        echo "error: unknown --target '$ARCH': use x86_64 or aarch64" >&2
        exit 2
        ;;
esac
BIN="$CARGO_TARGET_DIR/$TARGET/release/tog"
mkdir -p "$OUT"
"$OBJCOPY" --only-keep-debug "$BIN" "$OUT/tog.debug"
"$OBJCOPY" --strip-debug --strip-unneeded --add-gnu-debuglink="$OUT/tog.debug" "$BIN" "$OUT/tog"
chmod +x "$OUT/tog"
# Refuse a binary that is not static.
if ! file "$OUT/tog" | grep -q "static"; then
    echo "error: $OUT/tog is not statically linked: $(file "$OUT/tog")" >&2
    exit 1
fi
if ldd "$OUT/tog" >/dev/null 2>&1 && ! ldd "$OUT/tog" 2>&1 | grep -q "statically linked"; then
    echo "error: ldd lists shared libraries of $OUT/tog:" >&2
    ldd "$OUT/tog" >&2
    exit 1
fi
echo "$OUT/tog: $(du -h "$OUT/tog" | cut -f1) ($(stat -c %s "$OUT/tog") bytes), debug info $OUT/tog.debug: $(du -h "$OUT/tog.debug" | cut -f1)"
file "$OUT/tog"
