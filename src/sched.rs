//! Thread scheduling: a real-time priority (`SCHED_FIFO`) for the threads that keep PX4's
//! setpoint stream and the policy going while other processes load the CPU.
//!
//! Where the system refuses (no `CAP_SYS_NICE`, no `LimitRTPRIO` in the systemd unit), the
//! thread logs why and runs at normal priority: a refused priority is not a reason not to fly.

use std::io;

/// The highest priority a config may ask for; 99 is left to the kernel's own watchdogs.
pub const MAX_PRIORITY: u8 = 90;

/// Gives the calling thread `SCHED_FIFO` at `priority` (1..=[`MAX_PRIORITY`]); 0 leaves it alone.
pub fn set_realtime_priority(priority: u8) -> io::Result<()> {
    if priority == 0 {
        return Ok(());
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority.min(MAX_PRIORITY)),
    };
    // SAFETY: pthread_self() is the calling thread; `param` outlives the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::from_raw_os_error(rc))
    }
}

/// [`set_realtime_priority`] for the thread `name`, logging the outcome instead of failing;
/// says whether the priority was applied.
pub fn request_realtime(name: &str, priority: u8) -> bool {
    if priority == 0 {
        return false;
    }
    match set_realtime_priority(priority) {
        Ok(()) => {
            tracing::info!(thread = name, priority, "real-time priority (SCHED_FIFO)");
            true
        }
        Err(error) => {
            tracing::warn!(
                thread = name,
                priority,
                "real-time priority refused ({error}); running at normal priority (the systemd \
             unit grants it with LimitRTPRIO)"
            );
            false
        }
    }
}

/// Real-time priority for the calling thread until the scope is dropped; threads it spawns
/// meanwhile inherit it, so it is for a loop that spawns none.
pub struct RealtimeScope {
    applied: bool,
}

impl RealtimeScope {
    /// [`request_realtime`], undone on drop.
    pub fn enter(name: &str, priority: u8) -> Self {
        Self {
            applied: request_realtime(name, priority),
        }
    }
}

impl Drop for RealtimeScope {
    fn drop(&mut self) {
        if self.applied {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: as in set_realtime_priority.
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's scheduling policy and priority.
    fn current() -> io::Result<(i32, i32)> {
        let mut policy = 0;
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: both out-pointers are valid for the call.
        let rc =
            unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
        if rc == 0 {
            Ok((policy, param.sched_priority))
        } else {
            Err(io::Error::from_raw_os_error(rc))
        }
    }

    #[test]
    fn zero_leaves_the_thread_alone_and_a_priority_is_applied_or_refused_with_a_reason() {
        std::thread::spawn(|| {
            let before = current().unwrap();
            set_realtime_priority(0).unwrap();
            assert_eq!(current().unwrap(), before);
            match set_realtime_priority(5) {
                Ok(()) => assert_eq!(current().unwrap(), (libc::SCHED_FIFO, 5)),
                // Without the privilege (EPERM) the thread stays as it was.
                Err(_) => assert_eq!(current().unwrap(), before),
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_realtime_scope_gives_the_priority_back_when_it_ends() {
        std::thread::spawn(|| {
            let before = current().unwrap();
            {
                let _scope = RealtimeScope::enter("test", 7);
                let inside = current().unwrap();
                assert!(
                    inside == (libc::SCHED_FIFO, 7) || inside == before,
                    "{inside:?}"
                );
            }
            assert_eq!(current().unwrap(), (libc::SCHED_OTHER, 0));
        })
        .join()
        .unwrap();
    }
}
