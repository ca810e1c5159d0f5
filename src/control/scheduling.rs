//! Whether the host took the loop's core away during a cycle.
//!
//! A cycle's compute is timed by the wall clock, so a cycle in which the kernel scheduled the
//! loop's thread out (another thread, another process, the VM's own host) is timed with that
//! absence in it: on a shared 2-core machine such cycles reach hundreds of microseconds while
//! the loop's own work stays under fifty. The two are different findings (a slow cycle is
//! ours to fix; an interrupted one is what real-time priority and an isolated core are for),
//! so the loop keeps them apart.
//!
//! The kernel says when a thread is scheduled in without a system call: a software perf event
//! opened on the thread has a metadata page, mapped read-only, whose sequence word the kernel
//! bumps each time it updates the page, which it does whenever the event (and so the thread)
//! is scheduled in. Two reads of that word, one at each end of a stretch of compute, tell
//! whether the thread was away in between: two loads, no system call, nothing allocated.
//! Where perf events are not allowed (`perf_event_paranoid` 3, a seccomp filter) there is no
//! watch, and no cycle is known to be interrupted.

use std::os::fd::{FromRawFd, OwnedFd};
use std::ptr::NonNull;
use std::sync::atomic::{Ordering, compiler_fence};

/// `perf_event_attr`'s first version (`PERF_ATTR_SIZE_VER0`), all this needs.
const ATTRIBUTES_SIZE: usize = 64;
const PERF_TYPE_SOFTWARE: u32 = 1;
const PERF_COUNT_SW_CONTEXT_SWITCHES: u64 = 3;
/// `exclude_kernel` and `exclude_hv`: what an unprivileged thread may ask for about itself.
const EXCLUDE_KERNEL_AND_HYPERVISOR: u64 = (1 << 5) | (1 << 6);
/// Offset of `lock`, the sequence word, in `struct perf_event_mmap_page` (after `version`
/// and `compat_version`).
const LOCK_OFFSET: usize = 8;
/// `PERF_FLAG_FD_CLOEXEC`: the event's descriptor is not inherited by a child process.
const PERF_FLAG_FD_CLOEXEC: libc::c_ulong = 1 << 3;

/// The calling thread's scheduling, watched through a perf event's metadata page.
#[derive(Debug)]
pub struct SchedulingWatch {
    page: NonNull<u8>,
    length: usize,
    _event: OwnedFd,
}

// The page is shared memory the kernel writes and this process only reads (volatile, a word at
// a time): reading it from any thread is sound. It describes the thread that opened it.
unsafe impl Send for SchedulingWatch {}

impl SchedulingWatch {
    /// Watches the calling thread; `None` where the kernel does not allow it.
    pub fn open() -> Option<Self> {
        let mut attributes = [0u8; ATTRIBUTES_SIZE];
        attributes[0..4].copy_from_slice(&PERF_TYPE_SOFTWARE.to_ne_bytes());
        attributes[4..8].copy_from_slice(&(ATTRIBUTES_SIZE as u32).to_ne_bytes());
        attributes[8..16].copy_from_slice(&PERF_COUNT_SW_CONTEXT_SWITCHES.to_ne_bytes());
        attributes[40..48].copy_from_slice(&EXCLUDE_KERNEL_AND_HYPERVISOR.to_ne_bytes());
        // pid 0 and cpu -1: this thread, on whichever CPU it runs; no group, no flags.
        let fd = unsafe {
            libc::syscall(
                libc::SYS_perf_event_open,
                attributes.as_ptr(),
                0 as libc::pid_t,
                -1 as libc::c_int,
                -1 as libc::c_int,
                PERF_FLAG_FD_CLOEXEC,
            )
        };
        let fd = libc::c_int::try_from(fd).ok().filter(|&fd| fd >= 0)?;
        // Owned from here: closed on every way out.
        let event = unsafe { OwnedFd::from_raw_fd(fd) };
        let length = usize::try_from(unsafe { libc::sysconf(libc::_SC_PAGESIZE) })
            .ok()
            .filter(|&length| length >= LOCK_OFFSET + 4)?;
        let page = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                length,
                libc::PROT_READ,
                libc::MAP_SHARED,
                fd,
                0,
            )
        };
        if page == libc::MAP_FAILED {
            return None;
        }
        Some(Self {
            page: NonNull::new(page.cast())?,
            length,
            _event: event,
        })
    }

    /// The page's sequence word now: a different value later means the thread was scheduled
    /// in (so had been out) in between.
    pub fn stamp(&self) -> u32 {
        compiler_fence(Ordering::SeqCst);
        // In bounds (the page is at least LOCK_OFFSET + 4 long), aligned (a page start plus
        // 8), and mapped for as long as `self` lives.
        let word =
            unsafe { std::ptr::read_volatile(self.page.as_ptr().add(LOCK_OFFSET).cast::<u32>()) };
        compiler_fence(Ordering::SeqCst);
        word
    }
}

impl Drop for SchedulingWatch {
    fn drop(&mut self) {
        unsafe {
            libc::munmap(self.page.as_ptr().cast(), self.length);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Where the kernel allows the watch, a sleep (the thread leaves its core and comes back)
    /// always shows, and a stretch of arithmetic mostly does not.
    #[test]
    fn a_sleep_shows_as_an_absence_and_arithmetic_mostly_does_not() {
        let Some(watch) = SchedulingWatch::open() else {
            eprintln!("perf events not allowed here: nothing to check");
            return;
        };
        for _ in 0..5 {
            let before = watch.stamp();
            std::thread::sleep(std::time::Duration::from_millis(2));
            assert_ne!(watch.stamp(), before, "a sleep is a reschedule");
        }
        let mut quiet = 0;
        let mut sum = 0u64;
        for round in 0..1000u64 {
            let before = watch.stamp();
            for k in 0..1000u64 {
                sum = sum.wrapping_add(std::hint::black_box(k * round));
            }
            if watch.stamp() == before {
                quiet += 1;
            }
        }
        std::hint::black_box(sum);
        // A loaded CI host may take the core now and then; most microsecond stretches run
        // through.
        assert!(quiet > 500, "{quiet} of 1000 stretches uninterrupted");
    }
}
