//! Allocator settings for programs that run tog's models.
//!
//! candle allocates a fresh buffer for every tensor operation. glibc's
//! malloc serves buffers above its mmap threshold (at most 32 MiB by its own
//! adaptive rule) with a fresh `mmap` and unmaps them on free, so every such
//! operation pays page faults and zeroing for its whole output: in SAM's mask
//! decoder this was a quarter of the run time. [`reuse_freed_memory`] raises
//! the mmap and trim thresholds so large freed buffers stay in the heap and
//! are reused. The process keeps its peak heap until it exits, which suits a
//! command-line run; a long-lived embedding program may prefer not to call it.

/// Large threshold for both settings: 1 GiB.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const THRESHOLD: i32 = 1 << 30;

/// Tells glibc's malloc to serve allocations up to 1 GiB from the heap and
/// to keep up to 1 GiB of freed memory for reuse. Returns whether the
/// settings were applied (always `false` off glibc, where it does nothing).
/// Call it once, early in `main`, before threads start allocating.
pub fn reuse_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `mallopt` only changes malloc's tuning parameters; both
        // are valid parameters with in-range values.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, THRESHOLD) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, THRESHOLD) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn settings_apply_on_glibc() {
        let applied = super::reuse_freed_memory();
        assert_eq!(
            applied,
            cfg!(all(target_os = "linux", target_env = "gnu")),
            "mallopt should accept both settings on glibc and nothing happens elsewhere"
        );
        // Allocating and freeing a large buffer still works afterwards.
        let v = vec![1u8; 64 << 20];
        assert_eq!(v.iter().map(|&b| u64::from(b)).sum::<u64>(), 64 << 20);
    }
}
