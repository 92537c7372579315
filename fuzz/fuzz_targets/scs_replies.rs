//! Bytes from the servo bus, as the gimbal's serial thread reads them: the SCS driver cycles
//! (goal writes, position reads) against a port that answers with the fuzzer's bytes.
#![no_main]

use std::io::{self, Read, Write};
use std::time::Duration;

use gazepilot::gimbal::{GimbalCommand, GimbalConfig, GimbalDriver, ServoPort};
use gazepilot::time::ManualClock;
use libfuzzer_sys::fuzz_target;

/// Replies come from the input, a few bytes per read; writes vanish.
struct FuzzPort<'a> {
    replies: &'a [u8],
}

impl Read for FuzzPort<'_> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.replies.is_empty() {
            return Err(io::ErrorKind::TimedOut.into());
        }
        let n = buf.len().min(self.replies.len()).min(7);
        buf[..n].copy_from_slice(&self.replies[..n]);
        self.replies = &self.replies[n..];
        Ok(n)
    }
}

impl Write for FuzzPort<'_> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl ServoPort for FuzzPort<'_> {
    fn set_read_timeout(&mut self, _: Duration) -> io::Result<()> {
        Ok(())
    }

    fn discard_input(&mut self) -> io::Result<usize> {
        Ok(0)
    }
}

fuzz_target!(|data: &[u8]| {
    let port = FuzzPort { replies: data };
    let clock = ManualClock::new(0);
    let config = GimbalConfig::with_port("");
    let mut driver = GimbalDriver::new(port, &config, clock.shared());
    for _ in 0..=data.len() / 4 {
        clock.advance(Duration::from_millis(10));
        let feedback = driver.cycle(GimbalCommand::default());
        let _ = feedback.servo_timeout();
        if driver.port_mut().replies.is_empty() {
            break;
        }
    }
});
