//! Prints which SIMD build tog's run-time dispatch picks on this CPU
//! (`tools/check_cpu_paths.sh` runs it under emulated CPUs).

fn main() {
    #[cfg(target_arch = "x86_64")]
    {
        let f = |name: &str, on: bool| {
            if on {
                name.to_string()
            } else {
                format!("no-{name}")
            }
        };
        println!(
            "x86_64: {} {} {} → tog-nn loops use the {} build (builds this CPU runs: {})",
            f("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
            f("avx2", std::arch::is_x86_feature_detected!("avx2")),
            f("fma", std::arch::is_x86_feature_detected!("fma")),
            tog_nn::simd::path_name(),
            paths()
        );
    }
    #[cfg(target_arch = "aarch64")]
    println!(
        "aarch64: {} → tog-nn loops with a hand-written NEON build use the {} build, the others their (compiler-NEON) baseline build (builds this CPU runs: {})",
        if std::arch::is_aarch64_feature_detected!("neon") {
            "neon"
        } else {
            "no-neon"
        },
        tog_nn::simd::path_name(),
        paths()
    );
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    println!(
        "not x86_64 or aarch64: {} builds (builds this CPU runs: {})",
        tog_nn::simd::path_name(),
        paths()
    );
}

fn paths() -> String {
    let names: Vec<&str> = tog_nn::simd::available_paths()
        .into_iter()
        .map(|p| p.name())
        .collect();
    names.join(" ")
}
