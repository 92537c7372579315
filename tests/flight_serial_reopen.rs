//! The MAVLink link over a serial port that disappears and comes back, as a USB adapter does when
//! it is unplugged and plugged in again: the port is a pseudo-terminal behind a fixed symlink
//! (as udev names the adapter), PX4 is played on the pty's master side. While the port is gone
//! the heartbeat is lost (so the failsafe holds); once it is back the link reopens it on its own
//! and PX4 hears setpoints again. Waits are bounded polls, not timing assertions.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gazepilot::bus::{LatestReader, LatestWriter};
use gazepilot::flight::{FlightConfig, FlightHealth, FlightLink, LinkIo, Telemetry};
use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};
use serialport::{SerialPort, TTYPort};

const WAIT: Duration = Duration::from_secs(10);

/// PX4 on the master side of a pty whose slave is reachable at `link`: a heartbeat every
/// 100 ms, and a count of the setpoints it decodes.
struct PtyPx4 {
    setpoints: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl PtyPx4 {
    fn plug_in(link: &Path) -> Self {
        let (mut master, slave) = TTYPort::pair().expect("a pseudo-terminal");
        let slave_path = PathBuf::from(slave.name().expect("the slave's path"));
        let _ = std::fs::remove_file(link);
        std::os::unix::fs::symlink(&slave_path, link).expect("the device symlink");
        master.set_timeout(Duration::from_millis(10)).unwrap();
        let setpoints = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (setpoints, stop) = (setpoints.clone(), stop.clone());
            std::thread::spawn(move || serve(master, slave, &setpoints, &stop))
        };
        Self {
            setpoints,
            stop,
            thread: Some(thread),
        }
    }

    /// The adapter is pulled: both ends of the pty close and the device path goes away.
    fn unplug(mut self, link: &Path) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            thread.join().unwrap();
        }
        std::fs::remove_file(link).unwrap();
    }
}

impl Drop for PtyPx4 {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn serve(mut master: TTYPort, _slave: TTYPort, setpoints: &AtomicU64, stop: &AtomicBool) {
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 3 << 16,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    let mut bytes = Vec::new();
    mavlink::write_versioned_msg(&mut bytes, MavlinkVersion::V2, header, &heartbeat).unwrap();
    let mut next_heartbeat = Instant::now();
    let mut received = Vec::new();
    let mut chunk = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        if Instant::now() >= next_heartbeat {
            let _ = master.write_all(&bytes);
            next_heartbeat += Duration::from_millis(100);
        }
        if let Ok(n) = master.read(&mut chunk) {
            received.extend_from_slice(&chunk[..n]);
        }
        // Decode what is complete; a frame cut at the end of the buffer is simply lost.
        if received.len() > 256 {
            let mut reader = mavlink::MavlinkReader::new(&received[..]);
            while let Ok((_, message)) = reader.read_any_message::<MavMessage>() {
                if matches!(message, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)) {
                    setpoints.fetch_add(1, Ordering::Relaxed);
                }
            }
            received.clear();
        }
    }
}

fn wait_until(what: &str, done: impl Fn() -> bool) {
    let deadline = Instant::now() + WAIT;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn heartbeat_ok(health: &Arc<std::sync::Mutex<LatestReader<FlightHealth>>>) -> bool {
    health.lock().unwrap().get().is_some_and(|h| h.heartbeat_ok)
}

#[test]
fn an_unplugged_serial_port_is_reopened_when_it_comes_back() {
    let dir = tempfile::tempdir().unwrap();
    let link_path = dir.path().join("ttyPX4");
    let px4 = PtyPx4::plug_in(&link_path);
    let config = FlightConfig {
        connection: format!("serial:{}:921600", link_path.display()),
        heartbeat_timeout_ms: 1100,
        ..FlightConfig::default()
    };
    let mut health = LatestWriter::<FlightHealth>::new();
    let health_out = Arc::new(std::sync::Mutex::new(health.reader()));
    let link = FlightLink::start(
        &config,
        LinkIo {
            clock: gazepilot::time::MonotonicClock::shared(),
            commands: LatestWriter::new().reader(),
            telemetry: LatestWriter::<Telemetry>::new(),
            health,
            setpoint_log: None,
        },
    )
    .expect("the link opens the pty");

    wait_until("PX4's heartbeat", || heartbeat_ok(&health_out));
    wait_until("setpoints at PX4", || {
        px4.setpoints.load(Ordering::Relaxed) > 10
    });

    px4.unplug(&link_path);
    wait_until("the heartbeat failsafe", || !heartbeat_ok(&health_out));
    assert_eq!(
        link.stats().reopens,
        0,
        "nothing to reopen while the port is gone"
    );

    let px4 = PtyPx4::plug_in(&link_path);
    wait_until("the link to reopen the port", || link.stats().reopens >= 1);
    wait_until("PX4's heartbeat again", || heartbeat_ok(&health_out));
    wait_until("setpoints at the new port", || {
        px4.setpoints.load(Ordering::Relaxed) > 10
    });
    let stats = link.stop().expect("clean stop");
    assert_eq!(stats.reopens, 1, "{stats:?}");
    assert!(stats.receive_errors > 0, "the loss was seen: {stats:?}");
}
