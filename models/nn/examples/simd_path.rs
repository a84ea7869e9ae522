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
            "x86_64: {} {} {} → tog-nn loops use {}",
            f("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
            f("avx2", std::arch::is_x86_feature_detected!("avx2")),
            f("fma", std::arch::is_x86_feature_detected!("fma")),
            if std::arch::is_x86_feature_detected!("avx512f") {
                "AVX-512F"
            } else if std::arch::is_x86_feature_detected!("avx2") {
                "AVX2"
            } else {
                "the baseline (SSE2) build"
            }
        );
    }
    #[cfg(not(target_arch = "x86_64"))]
    println!("not x86_64: baseline builds");
}
