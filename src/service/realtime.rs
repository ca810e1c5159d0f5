//! The control thread's real-time set-up: SCHED_FIFO, locked memory, a CPU of its own.
//!
//! Each step is best effort: where the system does not permit it (no `CAP_SYS_NICE`, a
//! `LimitMEMLOCK` too small, a CPU that does not exist) the daemon says so once, with what to
//! change, and runs on: a cell on a desktop kernel still calibrates, only with more jitter.

use std::os::unix::thread::JoinHandleExt;
use std::thread::JoinHandle;

use crate::config::RealtimeConfig;

/// Locks the process's memory (now and future) so no page fault stalls the control loop.
/// Refused (with the reason) when the memory-lock limit is finite and the process is not
/// privileged: with `MCL_FUTURE` under a finite limit, a later allocation past it would fail
/// instead of merely page.
pub fn lock_memory() -> Result<(), String> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into the struct we own.
    if unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut limit) } != 0 {
        return Err(format!(
            "memory not locked: cannot read RLIMIT_MEMLOCK ({})",
            std::io::Error::last_os_error()
        ));
    }
    // SAFETY: geteuid has no preconditions.
    let privileged = unsafe { libc::geteuid() } == 0;
    if limit.rlim_cur != libc::RLIM_INFINITY && !privileged {
        return Err(format!(
            "memory not locked: the memory-lock limit is {} bytes; set LimitMEMLOCK=infinity \
             in the unit (or `ulimit -l unlimited`)",
            limit.rlim_cur
        ));
    }
    // SAFETY: mlockall takes flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(format!(
            "memory not locked: mlockall failed ({})",
            std::io::Error::last_os_error()
        ));
    }
    Ok(())
}

/// Gives `thread` the configured SCHED_FIFO priority and CPU. Returns what could not be done.
pub fn make_realtime<T>(thread: &JoinHandle<T>, settings: &RealtimeConfig) -> Vec<String> {
    let mut problems = Vec::new();
    let pthread = thread.as_pthread_t();
    if settings.priority > 0 {
        let parameters = libc::sched_param {
            sched_priority: settings.priority as i32,
        };
        // SAFETY: `pthread` is a live thread (we hold its join handle); the parameters are ours.
        let error = unsafe { libc::pthread_setschedparam(pthread, libc::SCHED_FIFO, &parameters) };
        if error != 0 {
            problems.push(format!(
                "the control thread runs without real-time priority: SCHED_FIFO {} refused ({}); \
                 grant LimitRTPRIO={} (or CAP_SYS_NICE)",
                settings.priority,
                std::io::Error::from_raw_os_error(error),
                settings.priority
            ));
        }
    }
    if let Some(cpu) = settings.cpu {
        let available = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cpu >= libc::CPU_SETSIZE as usize {
            problems.push(format!(
                "the control thread is not pinned: CPU {cpu} is beyond the {} a CPU set holds",
                libc::CPU_SETSIZE
            ));
            return problems;
        }
        // SAFETY: cpu_set_t is plain data; CPU_ZERO/CPU_SET write into the set we own, with an
        // index below CPU_SETSIZE (checked by the configuration).
        let error = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_ZERO(&mut set);
            libc::CPU_SET(cpu, &mut set);
            libc::pthread_setaffinity_np(pthread, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if error != 0 {
            problems.push(format!(
                "the control thread is not pinned: CPU {cpu} refused ({}; this machine has {available})",
                std::io::Error::from_raw_os_error(error)
            ));
        }
    }
    problems
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parked() -> (JoinHandle<()>, std::sync::mpsc::Sender<()>) {
        let (stop, wait) = std::sync::mpsc::channel::<()>();
        let thread = std::thread::spawn(move || {
            let _ = wait.recv();
        });
        (thread, stop)
    }

    #[test]
    fn nothing_asked_nothing_refused() {
        let (thread, stop) = parked();
        let settings = RealtimeConfig {
            priority: 0,
            lock_memory: false,
            cpu: None,
        };
        assert!(make_realtime(&thread, &settings).is_empty());
        drop(stop);
        thread.join().unwrap();
    }

    #[test]
    fn sched_fifo_is_set_or_refused_with_what_to_grant() {
        let (thread, stop) = parked();
        let settings = RealtimeConfig {
            priority: 10,
            lock_memory: false,
            cpu: None,
        };
        let problems = make_realtime(&thread, &settings);
        let mut policy = 0;
        let mut parameters = libc::sched_param { sched_priority: 0 };
        // SAFETY: the thread is alive (parked until `stop` drops); the out-parameters are ours.
        let error = unsafe {
            libc::pthread_getschedparam(thread.as_pthread_t(), &mut policy, &mut parameters)
        };
        assert_eq!(error, 0);
        if problems.is_empty() {
            assert_eq!(policy, libc::SCHED_FIFO);
            assert_eq!(parameters.sched_priority, 10);
        } else {
            // Not privileged here: one warning naming the limit to grant, and no change.
            assert_eq!(problems.len(), 1, "{problems:?}");
            assert!(problems[0].contains("LimitRTPRIO"), "{}", problems[0]);
            assert_ne!(policy, libc::SCHED_FIFO);
        }
        drop(stop);
        thread.join().unwrap();
    }

    #[test]
    fn a_cpu_that_is_not_there_is_a_warning_not_a_failure() {
        let (thread, stop) = parked();
        let available = std::thread::available_parallelism().map_or(1, |n| n.get());
        for cpu in [available + 7, 5000] {
            let settings = RealtimeConfig {
                priority: 0,
                lock_memory: false,
                cpu: Some(cpu),
            };
            let problems = make_realtime(&thread, &settings);
            assert_eq!(problems.len(), 1, "{problems:?}");
            assert!(problems[0].contains("not pinned"), "{}", problems[0]);
        }
        drop(stop);
        thread.join().unwrap();
    }
}
