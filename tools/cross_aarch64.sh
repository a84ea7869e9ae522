#!/usr/bin/env bash
# Runs cargo for aarch64 Linux with Debian's cross toolchain, and runs what it
# builds (tests, benches, `cargo run`) under qemu-aarch64 user-mode emulation.
#
#   tools/cross_aarch64.sh test -p tog-kernels        # unit + property tests, emulated
#   tools/cross_aarch64.sh bench -p tog-kernels --bench popcount -- --quick
#   tools/cross_aarch64.sh build --release --bin tog
#
# Rustup's target downloads are not reachable from every machine, so this uses
# Debian's packaged Rust (rustc-web, cargo-web: /usr/bin/rustc, /usr/bin/cargo)
# with its aarch64 standard library (libstd-rust-web-dev:arm64), the GNU cross
# linker (gcc-aarch64-linux-gnu, libc6-dev-arm64-cross) and qemu-user. Missing
# packages are installed with apt-get when this runs as root and apt-get
# works; otherwise it stops and names them.
#
# CARGO_TARGET_DIR defaults to target/aarch64 in the clone: another compiler
# and target would only invalidate the native build's cache.
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET=aarch64-unknown-linux-gnu
RUSTC_BIN=/usr/bin/rustc
CARGO_BIN=/usr/bin/cargo

have_std() { [ -d "$("$RUSTC_BIN" --print sysroot 2>/dev/null)/lib/rustlib/$TARGET/lib" ]; }
missing() {
    local m=()
    [ -x "$RUSTC_BIN" ] || m+=(rustc-web)
    [ -x "$CARGO_BIN" ] || m+=(cargo-web)
    { [ -x "$RUSTC_BIN" ] && have_std; } || m+=(libstd-rust-web-dev:arm64)
    command -v aarch64-linux-gnu-gcc >/dev/null || m+=(gcc-aarch64-linux-gnu)
    [ -e /usr/aarch64-linux-gnu/lib/libc.a ] || m+=(libc6-dev-arm64-cross)
    command -v qemu-aarch64 >/dev/null || m+=(qemu-user)
    echo "${m[@]:-}"
}
need=$(missing)
if [ -n "$need" ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "installing the aarch64 cross toolchain: $need" >&2
        { dpkg --print-foreign-architectures | grep -qx arm64 || dpkg --add-architecture arm64; } &&
            apt-get update -qq >/dev/null &&
            # shellcheck disable=SC2086 # one word per package
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $need >/dev/null ||
            echo "warning: apt-get could not install: $need" >&2
        need=$(missing)
    fi
    if [ -n "$need" ]; then
        echo "error: the aarch64 cross build needs these Debian packages: $need" >&2
        echo "  (as root: dpkg --add-architecture arm64 && apt-get update && apt-get install $need)" >&2
        exit 1
    fi
fi

export RUSTC="$RUSTC_BIN"
export RUSTDOC=/usr/bin/rustdoc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
# Dynamically linked test binaries load the arm64 glibc of libc6:arm64 (a
# dependency of libstd-rust-web-dev:arm64) from /; the cross glibc under
# /usr/aarch64-linux-gnu hangs at the first thread spawn under qemu 7.2.
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L /"
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/aarch64}"
# rustup's cargo would pick the rustup toolchain's rustc for build scripts;
# Debian's cargo with Debian's rustc builds both the host and the target side.
sub="$1"
shift
exec "$CARGO_BIN" "$sub" --target "$TARGET" "$@"
