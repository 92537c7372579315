//! The servo side of an SCS bus: a pure state machine from instruction bytes to reply bytes,
//! plus [`PtyServoBus`], which serves it on a pseudo-terminal so the real serial driver can
//! talk to it through a device path. Used by the tests here and by the simulator.
//!
//! Each emulated servo has a register table; goal position (42) and present position (56)
//! are the ones that matter. By default the present position follows the goal at once; a
//! simulator that models motion turns `follow_goal` off and sets the present position itself.
//! Faults (bad checksum, wrong id, truncation, garbage, silence) can be injected into replies.

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::time::Duration;

use super::driver::ServoPort;

use super::scs::{
    self, Instruction, Packet, PacketParser, BROADCAST_ID, GOAL_POSITION, POSITION_MAX,
    PRESENT_POSITION,
};

/// Status error flag for an instruction the servo cannot carry out (bad address, bad value).
pub const ERROR_INSTRUCTION: u8 = 0x40;
/// Status error flag for a goal position outside the allowed angle range.
pub const ERROR_ANGLE: u8 = 0x02;

/// One emulated servo.
#[derive(Debug, Clone)]
pub struct EmulatedServo {
    pub id: u8,
    registers: [u8; 256],
    /// A silent servo ignores everything (unplugged, brown-out).
    pub silent: bool,
    /// Whether the present position jumps to each new goal.
    pub follow_goal: bool,
}

impl EmulatedServo {
    pub fn new(id: u8, position: u16) -> Self {
        let mut servo = Self {
            id,
            registers: [0; 256],
            silent: false,
            follow_goal: true,
        };
        servo.set_u16(GOAL_POSITION, position.min(POSITION_MAX));
        servo.set_present_position(position);
        servo
    }

    fn get_u16(&self, address: u8) -> u16 {
        let a = usize::from(address);
        u16::from_be_bytes([self.registers[a], self.registers[(a + 1) % 256]])
    }

    fn set_u16(&mut self, address: u8, value: u16) {
        let a = usize::from(address);
        let [hi, lo] = value.to_be_bytes();
        self.registers[a] = hi;
        self.registers[(a + 1) % 256] = lo;
    }

    pub fn goal_position(&self) -> u16 {
        self.get_u16(GOAL_POSITION)
    }

    pub fn present_position(&self) -> u16 {
        self.get_u16(PRESENT_POSITION)
    }

    /// Sets the potentiometer reading (clamped to 0..=1023).
    pub fn set_present_position(&mut self, position: u16) {
        self.set_u16(PRESENT_POSITION, position.min(POSITION_MAX));
    }

    /// Applies a write of `data` at `address`; returns the status error flags.
    fn write(&mut self, address: u8, data: &[u8]) -> u8 {
        let start = usize::from(address);
        if start + data.len() > self.registers.len() {
            return ERROR_INSTRUCTION;
        }
        let goal = usize::from(GOAL_POSITION);
        if start <= goal && goal + 2 <= start + data.len() {
            let offset = goal - start;
            let value = u16::from_be_bytes([data[offset], data[offset + 1]]);
            if value > POSITION_MAX {
                return ERROR_ANGLE;
            }
        }
        self.registers[start..start + data.len()].copy_from_slice(data);
        if self.follow_goal {
            let goal = self.goal_position();
            self.set_present_position(goal);
        }
        0
    }
}

/// A fault applied to the next reply the bus sends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fault {
    /// Flip the checksum byte.
    CorruptChecksum,
    /// Answer with another id in the header (checksum recomputed, so only the id is wrong).
    ReplyAsId(u8),
    /// Send only the first `keep` bytes of the reply.
    Truncate { keep: usize },
    /// Send these bytes before the reply.
    GarbageBefore(Vec<u8>),
    /// Send no reply at all.
    Drop,
    /// Report these error flags (overheat 0x04, overload 0x20, ...) instead of 0.
    ErrorFlags(u8),
}

/// Counts of what the bus received, for assertions and diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    pub frames: u64,
    pub bad_frames: u64,
    pub replies: u64,
    pub sync_writes: u64,
}

/// Several servos sharing one bus.
#[derive(Debug, Clone)]
pub struct ServoBusEmulator {
    servos: Vec<EmulatedServo>,
    faults: VecDeque<Fault>,
    stats: BusStats,
    reply: [u8; scs::MAX_FRAME_LEN],
}

impl ServoBusEmulator {
    pub fn new(servos: Vec<EmulatedServo>) -> Self {
        Self {
            servos,
            faults: VecDeque::new(),
            stats: BusStats::default(),
            reply: [0; scs::MAX_FRAME_LEN],
        }
    }

    /// The usual pan-tilt: two servos at the given ids, both centred.
    pub fn pan_tilt(pan_id: u8, tilt_id: u8) -> Self {
        Self::new(vec![
            EmulatedServo::new(pan_id, 512),
            EmulatedServo::new(tilt_id, 512),
        ])
    }

    pub fn servo(&self, id: u8) -> Option<&EmulatedServo> {
        self.servos.iter().find(|s| s.id == id)
    }

    pub fn servo_mut(&mut self, id: u8) -> Option<&mut EmulatedServo> {
        self.servos.iter_mut().find(|s| s.id == id)
    }

    pub fn stats(&self) -> BusStats {
        self.stats
    }

    /// Queues a fault for the next reply (faults apply in order, one per reply).
    pub fn inject(&mut self, fault: Fault) {
        self.faults.push_back(fault);
    }

    pub fn pending_faults(&self) -> usize {
        self.faults.len()
    }

    /// Handles one decoded instruction frame, appending any reply bytes to `out`.
    pub fn handle_frame(&mut self, frame: &Packet, out: &mut Vec<u8>) {
        self.stats.frames += 1;
        let Some(instruction) = Instruction::from_code(frame.code) else {
            return;
        };
        if instruction == Instruction::SyncWrite {
            self.stats.sync_writes += 1;
            self.sync_write(frame.params());
            return;
        }
        if frame.id == BROADCAST_ID {
            // Broadcast WRITE: everyone obeys, nobody answers.
            if let (Instruction::Write, [address, data @ ..]) = (instruction, frame.params()) {
                for servo in self.servos.iter_mut().filter(|s| !s.silent) {
                    servo.write(*address, data);
                }
            }
            return;
        }
        let Some(servo) = self.servos.iter_mut().find(|s| s.id == frame.id) else {
            return;
        };
        if servo.silent {
            return;
        }
        let id = servo.id;
        let mut data = [0u8; scs::MAX_PARAMS];
        let (error, data_len) = match (instruction, frame.params()) {
            (Instruction::Ping, _) => (0, 0),
            (Instruction::Read, &[address, count]) => {
                let (start, count) = (usize::from(address), usize::from(count));
                if start + count > servo.registers.len() || count > scs::MAX_PARAMS {
                    (ERROR_INSTRUCTION, 0)
                } else {
                    data[..count].copy_from_slice(&servo.registers[start..start + count]);
                    (0, count)
                }
            }
            (Instruction::Write, [address, payload @ ..]) => (servo.write(*address, payload), 0),
            _ => (ERROR_INSTRUCTION, 0),
        };
        self.reply_with(id, error, &data[..data_len], out);
    }

    fn sync_write(&mut self, params: &[u8]) {
        let [address, per_servo, rest @ ..] = params else {
            return;
        };
        let stride = usize::from(*per_servo) + 1;
        if stride == 1 {
            return;
        }
        for entry in rest.chunks_exact(stride) {
            if let Some(servo) = self
                .servos
                .iter_mut()
                .find(|s| s.id == entry[0] && !s.silent)
            {
                servo.write(*address, &entry[1..]);
            }
        }
    }

    fn reply_with(&mut self, id: u8, error: u8, params: &[u8], out: &mut Vec<u8>) {
        let Ok(n) = scs::encode_status(&mut self.reply, id, error, params) else {
            return;
        };
        self.stats.replies += 1;
        match self.faults.pop_front() {
            None => out.extend_from_slice(&self.reply[..n]),
            Some(Fault::CorruptChecksum) => {
                self.reply[n - 1] ^= 0xA5;
                out.extend_from_slice(&self.reply[..n]);
            }
            Some(Fault::ReplyAsId(other)) => {
                if let Ok(m) = scs::encode_status(&mut self.reply, other, error, params) {
                    out.extend_from_slice(&self.reply[..m]);
                }
            }
            Some(Fault::Truncate { keep }) => out.extend_from_slice(&self.reply[..keep.min(n)]),
            Some(Fault::GarbageBefore(garbage)) => {
                out.extend_from_slice(&garbage);
                out.extend_from_slice(&self.reply[..n]);
            }
            Some(Fault::Drop) => {}
            Some(Fault::ErrorFlags(flags)) => {
                if let Ok(m) = scs::encode_status(&mut self.reply, id, flags, params) {
                    out.extend_from_slice(&self.reply[..m]);
                }
            }
        }
    }
}

/// A byte-stream front end: decodes instruction frames from raw bytes and answers them.
#[derive(Default)]
pub struct ServoBusStream {
    parser: PacketParser,
}

impl ServoBusStream {
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes from the host; replies are appended to `out`.
    pub fn feed(&mut self, bus: &mut ServoBusEmulator, mut input: &[u8], out: &mut Vec<u8>) {
        while !input.is_empty() {
            let n = self.parser.push(input);
            input = &input[n..];
            while let Some(result) = self.parser.next_frame() {
                match result {
                    Ok(frame) => bus.handle_frame(&frame, out),
                    Err(_) => bus.stats.bad_frames += 1,
                }
            }
        }
    }
}

#[cfg(unix)]
pub use pty::PtyServoBus;

#[cfg(unix)]
mod pty {
    use std::io::{self, Read, Write};
    use std::path::{Path, PathBuf};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex, MutexGuard};
    use std::thread::JoinHandle;
    use std::time::Duration;

    use serialport::{SerialPort, TTYPort};

    use super::{ServoBusEmulator, ServoBusStream};

    /// A [`ServoBusEmulator`] served on the master side of a pseudo-terminal. Open
    /// [`path`](Self::path) like any serial device (the baud rate is ignored by a pty).
    pub struct PtyServoBus {
        path: PathBuf,
        bus: Arc<Mutex<ServoBusEmulator>>,
        stop: Arc<AtomicBool>,
        thread: Option<JoinHandle<()>>,
    }

    impl PtyServoBus {
        pub fn spawn(bus: ServoBusEmulator) -> io::Result<Self> {
            let (mut master, slave) = TTYPort::pair().map_err(io::Error::from)?;
            let path = slave
                .name()
                .map(PathBuf::from)
                .ok_or_else(|| io::Error::other("the pseudo-terminal has no slave device path"))?;
            master.set_timeout(Duration::from_millis(10))?;
            let bus = Arc::new(Mutex::new(bus));
            let stop = Arc::new(AtomicBool::new(false));
            let thread = {
                let (bus, stop) = (Arc::clone(&bus), Arc::clone(&stop));
                std::thread::Builder::new()
                    .name("scs-emulator".into())
                    .spawn(move || serve(master, slave, &bus, &stop))?
            };
            Ok(Self {
                path,
                bus,
                stop,
                thread: Some(thread),
            })
        }

        /// The device path a driver opens, e.g. /dev/pts/7.
        pub fn path(&self) -> &Path {
            &self.path
        }

        /// Locks the emulator to inspect it or inject faults.
        pub fn bus(&self) -> MutexGuard<'_, ServoBusEmulator> {
            // A panic in the serving thread poisons the lock; the state is still usable.
            crate::bus::lock(&self.bus)
        }
    }

    impl Drop for PtyServoBus {
        fn drop(&mut self) {
            self.stop.store(true, Ordering::Relaxed);
            if let Some(thread) = self.thread.take() {
                let _ = thread.join();
            }
        }
    }

    fn serve(
        mut master: TTYPort,
        // Held open so the master never sees a hang-up while drivers close and reopen the
        // device.
        _slave: TTYPort,
        bus: &Mutex<ServoBusEmulator>,
        stop: &AtomicBool,
    ) {
        let mut stream = ServoBusStream::new();
        let mut input = [0u8; 256];
        let mut output = Vec::with_capacity(1024);
        while !stop.load(Ordering::Relaxed) {
            match master.read(&mut input) {
                Ok(0) => std::thread::sleep(Duration::from_millis(1)),
                Ok(n) => {
                    output.clear();
                    {
                        let mut bus = crate::bus::lock(bus);
                        stream.feed(&mut bus, &input[..n], &mut output);
                    }
                    if !output.is_empty() {
                        if let Err(e) = master.write_all(&output) {
                            tracing::debug!("scs emulator: reply not written: {e}");
                        }
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    tracing::debug!("scs emulator: read error: {e}");
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
        }
    }
}

/// The emulator behind an in-memory port: replies are ready as soon as a request is
/// written, and an empty input times out at once, so cycles do not depend on wall time.
pub struct LoopbackPort {
    pub bus: ServoBusEmulator,
    stream: ServoBusStream,
    pending: VecDeque<u8>,
    scratch: Vec<u8>,
}

impl LoopbackPort {
    pub fn new(bus: ServoBusEmulator) -> Self {
        Self {
            bus,
            stream: ServoBusStream::new(),
            pending: VecDeque::new(),
            scratch: Vec::new(),
        }
    }
}

impl Read for LoopbackPort {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.pending.is_empty() {
            return Err(io::ErrorKind::TimedOut.into());
        }
        let n = buf.len().min(self.pending.len());
        for (dst, src) in buf.iter_mut().zip(self.pending.drain(..n)) {
            *dst = src;
        }
        Ok(n)
    }
}

impl Write for LoopbackPort {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.scratch.clear();
        self.stream.feed(&mut self.bus, buf, &mut self.scratch);
        self.pending.extend(self.scratch.iter().copied());
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl ServoPort for LoopbackPort {
    fn set_read_timeout(&mut self, _: Duration) -> io::Result<()> {
        Ok(())
    }

    fn discard_input(&mut self) -> io::Result<usize> {
        let n = self.pending.len();
        self.pending.clear();
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exchange(
        bus: &mut ServoBusEmulator,
        request: &[u8],
    ) -> Vec<Result<Packet, scs::PacketError>> {
        let mut stream = ServoBusStream::new();
        let mut out = Vec::new();
        stream.feed(bus, request, &mut out);
        let mut parser = PacketParser::new();
        parser.push(&out);
        std::iter::from_fn(|| parser.next_frame()).collect()
    }

    #[test]
    fn read_returns_the_present_position_big_endian() {
        let mut bus = ServoBusEmulator::pan_tilt(1, 2);
        bus.servo_mut(2).unwrap().set_present_position(0x0155);
        let mut buf = [0u8; 16];
        let n = scs::encode_read_present_position(&mut buf, 2).unwrap();
        let replies = exchange(&mut bus, &buf[..n]);
        let frame = replies[0].unwrap();
        assert_eq!(scs::decode_position_reply(&frame, 2), Ok(0x0155));
    }

    #[test]
    fn sync_write_moves_both_servos_without_a_reply() {
        let mut bus = ServoBusEmulator::pan_tilt(1, 2);
        let mut buf = [0u8; 32];
        let n = scs::encode_sync_write_goal_positions(&mut buf, &[(1, 100), (2, 900)]).unwrap();
        assert!(exchange(&mut bus, &buf[..n]).is_empty());
        assert_eq!(bus.servo(1).unwrap().goal_position(), 100);
        assert_eq!(bus.servo(2).unwrap().goal_position(), 900);
        assert_eq!(bus.servo(2).unwrap().present_position(), 900);
        assert_eq!(bus.stats().sync_writes, 1);
    }

    #[test]
    fn write_and_ping_are_acknowledged_and_bad_goal_is_flagged() {
        let mut bus = ServoBusEmulator::pan_tilt(1, 2);
        let mut buf = [0u8; 16];
        let n = scs::encode_write_goal_position(&mut buf, 1, 700).unwrap();
        let ack = exchange(&mut bus, &buf[..n])[0].unwrap();
        assert_eq!((ack.id, ack.code, ack.params().len()), (1, 0, 0));
        assert_eq!(bus.servo(1).unwrap().goal_position(), 700);

        let n = scs::encode_write_u16(&mut buf, 1, GOAL_POSITION, 5000).unwrap();
        let nack = exchange(&mut bus, &buf[..n])[0].unwrap();
        assert_eq!(nack.code, ERROR_ANGLE);
        assert_eq!(bus.servo(1).unwrap().goal_position(), 700);

        let n = scs::encode_ping(&mut buf, 2).unwrap();
        assert_eq!(exchange(&mut bus, &buf[..n])[0].unwrap().id, 2);
        let n = scs::encode_ping(&mut buf, 9).unwrap();
        assert!(
            exchange(&mut bus, &buf[..n]).is_empty(),
            "no servo 9 on the bus"
        );
    }

    #[test]
    fn manual_present_position_is_independent_of_goal() {
        let mut bus = ServoBusEmulator::pan_tilt(1, 2);
        let servo = bus.servo_mut(1).unwrap();
        servo.follow_goal = false;
        servo.set_present_position(300);
        let mut buf = [0u8; 16];
        let n = scs::encode_write_goal_position(&mut buf, 1, 700).unwrap();
        exchange(&mut bus, &buf[..n]);
        assert_eq!(bus.servo(1).unwrap().present_position(), 300);
    }

    #[test]
    fn injected_faults_shape_the_next_replies_in_order() {
        let mut bus = ServoBusEmulator::pan_tilt(1, 2);
        let mut buf = [0u8; 16];
        let n = scs::encode_read_present_position(&mut buf, 1).unwrap();
        bus.inject(Fault::CorruptChecksum);
        bus.inject(Fault::ReplyAsId(7));
        bus.inject(Fault::Truncate { keep: 4 });
        bus.inject(Fault::Drop);
        assert!(matches!(
            exchange(&mut bus, &buf[..n])[..],
            [Err(scs::PacketError::BadChecksum { id: 1, .. })]
        ));
        assert_eq!(exchange(&mut bus, &buf[..n])[0].unwrap().id, 7);
        assert!(exchange(&mut bus, &buf[..n]).is_empty());
        assert!(exchange(&mut bus, &buf[..n]).is_empty());
        assert_eq!(exchange(&mut bus, &buf[..n])[0].unwrap().id, 1);
        assert_eq!(bus.pending_faults(), 0);
    }

    #[test]
    fn silent_servo_never_answers_until_it_speaks_again() {
        let mut bus = ServoBusEmulator::pan_tilt(1, 2);
        bus.servo_mut(1).unwrap().silent = true;
        let mut buf = [0u8; 16];
        let n = scs::encode_read_present_position(&mut buf, 1).unwrap();
        assert!(exchange(&mut bus, &buf[..n]).is_empty());
        bus.servo_mut(1).unwrap().silent = false;
        assert_eq!(exchange(&mut bus, &buf[..n]).len(), 1);
    }

    #[test]
    fn corrupted_requests_are_counted_not_obeyed() {
        let mut bus = ServoBusEmulator::pan_tilt(1, 2);
        let mut buf = [0u8; 16];
        let n = scs::encode_write_goal_position(&mut buf, 1, 800).unwrap();
        buf[n - 1] ^= 1;
        assert!(exchange(&mut bus, &buf[..n]).is_empty());
        assert_eq!(bus.stats().bad_frames, 1);
        assert_eq!(bus.servo(1).unwrap().goal_position(), 512);
    }
}
