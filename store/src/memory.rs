//! Memory the process freed, handed back to the system.

/// Hands the memory freed so far back to the system. glibc's malloc keeps freed memory
/// in its (per-thread) arenas for reuse, and returns a heap's pages only when its top is
/// free: after a large job (a partition derived, a period sealed or fused) the freed
/// memory stays resident, and each job's peak starts from the previous one's leftovers,
/// so a long-running process's RSS creeps up with the number of jobs instead of following
/// the largest one. Calling this after each such job keeps RSS at the working set. A few
/// milliseconds; nothing elsewhere than glibc.
pub fn return_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free memory; it has no preconditions.
    unsafe {
        libc::malloc_trim(0);
    }
}
