//! Feetech SCS bus-servo protocol: a pure codec, no I/O.
//!
//! Every packet, instruction (host -> servo) or status (servo -> host), has the same frame:
//!
//! ```text
//! FF FF  ID  LEN  CODE  PARAMS...  CHK
//! ```
//!
//! where `CODE` is the instruction (host -> servo) or the error flags (servo -> host),
//! `LEN = params + 2` and `CHK = !(ID + LEN + CODE + sum(PARAMS)) & 0xFF`. SCS servos store
//! 16-bit registers big-endian (the newer STS series is little-endian: not handled here).
//!
//! Encoders write into caller-provided buffers so the serial loop allocates nothing per cycle;
//! [`PacketParser`] decodes a byte stream incrementally and resynchronises on garbage.

use thiserror::Error;

/// The two header bytes that start every frame.
pub const HEADER: [u8; 2] = [0xFF, 0xFF];
/// Broadcast id: every servo obeys, none answers (used by SYNC_WRITE).
pub const BROADCAST_ID: u8 = 0xFE;
/// Largest id a single servo can have (0xFE is broadcast, 0xFF cannot follow the header).
pub const MAX_SERVO_ID: u8 = 0xFD;
/// Largest parameter count: LEN is one byte and counts the code and the checksum too.
pub const MAX_PARAMS: usize = 255 - 2;
/// Largest frame on the wire: header, id, len, then LEN bytes.
pub const MAX_FRAME_LEN: usize = 4 + 255;

/// Goal position register (2 bytes, big-endian on SCS).
pub const GOAL_POSITION: u8 = 0x2A;
/// Present position register (2 bytes, big-endian on SCS): the potentiometer reading.
pub const PRESENT_POSITION: u8 = 0x38;
/// Largest position value of the 10-bit SCS position registers.
pub const POSITION_MAX: u16 = 1023;

/// Instruction codes the runtime and the emulator use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Instruction {
    Ping = 0x01,
    Read = 0x02,
    Write = 0x03,
    SyncWrite = 0x83,
}

impl Instruction {
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0x01 => Some(Self::Ping),
            0x02 => Some(Self::Read),
            0x03 => Some(Self::Write),
            0x83 => Some(Self::SyncWrite),
            _ => None,
        }
    }
}

/// Why a packet could not be encoded. Encoding never panics: bad input is an error.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error("output buffer too small: packet needs {needed} bytes, buffer has {available}")]
    BufferTooSmall { needed: usize, available: usize },
    #[error("{count} parameter bytes do not fit one SCS packet (at most {MAX_PARAMS})")]
    TooManyParams { count: usize },
    #[error("servo id {id} is not allowed here (expected 0..={MAX_SERVO_ID})")]
    InvalidId { id: u8 },
    #[error("position {value} is out of the SCS range 0..={POSITION_MAX}")]
    PositionOutOfRange { value: u16 },
}

/// The checksum over id, length, code and parameters.
pub fn checksum(id: u8, len: u8, code: u8, params: &[u8]) -> u8 {
    let sum = params.iter().fold(
        u32::from(id) + u32::from(len) + u32::from(code),
        |acc, &b| acc + u32::from(b),
    );
    !(sum as u8)
}

/// Size in bytes of a frame carrying `params` parameter bytes.
pub const fn frame_len(params: usize) -> usize {
    6 + params
}

/// Writes one frame (instruction or status: the layout is the same) into `out` and returns
/// its length. `params` must already be in wire order.
pub fn encode_frame(out: &mut [u8], id: u8, code: u8, params: &[u8]) -> Result<usize, EncodeError> {
    if params.len() > MAX_PARAMS {
        return Err(EncodeError::TooManyParams {
            count: params.len(),
        });
    }
    if id == 0xFF {
        return Err(EncodeError::InvalidId { id });
    }
    let needed = frame_len(params.len());
    if out.len() < needed {
        return Err(EncodeError::BufferTooSmall {
            needed,
            available: out.len(),
        });
    }
    let len = (params.len() + 2) as u8;
    out[..2].copy_from_slice(&HEADER);
    out[2] = id;
    out[3] = len;
    out[4] = code;
    out[5..5 + params.len()].copy_from_slice(params);
    out[5 + params.len()] = checksum(id, len, code, params);
    Ok(needed)
}

fn check_servo_id(id: u8) -> Result<(), EncodeError> {
    if id > MAX_SERVO_ID {
        Err(EncodeError::InvalidId { id })
    } else {
        Ok(())
    }
}

fn check_position(value: u16) -> Result<[u8; 2], EncodeError> {
    if value > POSITION_MAX {
        Err(EncodeError::PositionOutOfRange { value })
    } else {
        Ok(value.to_be_bytes())
    }
}

/// PING one servo; it answers with an empty status packet.
pub fn encode_ping(out: &mut [u8], id: u8) -> Result<usize, EncodeError> {
    check_servo_id(id)?;
    encode_frame(out, id, Instruction::Ping as u8, &[])
}

/// READ `count` bytes starting at register `address`.
pub fn encode_read(out: &mut [u8], id: u8, address: u8, count: u8) -> Result<usize, EncodeError> {
    check_servo_id(id)?;
    encode_frame(out, id, Instruction::Read as u8, &[address, count])
}

/// READ the present position (2 bytes at register 56).
pub fn encode_read_present_position(out: &mut [u8], id: u8) -> Result<usize, EncodeError> {
    encode_read(out, id, PRESENT_POSITION, 2)
}

/// WRITE a 16-bit big-endian value at register `reg`.
pub fn encode_write_u16(out: &mut [u8], id: u8, reg: u8, value: u16) -> Result<usize, EncodeError> {
    check_servo_id(id)?;
    let [hi, lo] = value.to_be_bytes();
    encode_frame(out, id, Instruction::Write as u8, &[reg, hi, lo])
}

/// WRITE the goal position (register 42) of one servo.
pub fn encode_write_goal_position(out: &mut [u8], id: u8, goal: u16) -> Result<usize, EncodeError> {
    check_position(goal)?;
    encode_write_u16(out, id, GOAL_POSITION, goal)
}

/// Largest number of servos one SYNC_WRITE of goal positions can address.
pub const MAX_SYNC_POSITIONS: usize = (MAX_PARAMS - 2) / 3;

/// SYNC_WRITE goal positions to several servos in one broadcast frame (no servo answers).
/// Params: start address, bytes per servo, then `id, hi, lo` for each servo.
pub fn encode_sync_write_goal_positions(
    out: &mut [u8],
    targets: &[(u8, u16)],
) -> Result<usize, EncodeError> {
    if targets.len() > MAX_SYNC_POSITIONS {
        return Err(EncodeError::TooManyParams {
            count: 2 + 3 * targets.len(),
        });
    }
    // Room for the params on the stack: no allocation on the per-cycle path.
    let mut params = [0u8; MAX_PARAMS];
    params[0] = GOAL_POSITION;
    params[1] = 2;
    for (i, &(id, position)) in targets.iter().enumerate() {
        check_servo_id(id)?;
        let [hi, lo] = check_position(position)?;
        params[2 + 3 * i..5 + 3 * i].copy_from_slice(&[id, hi, lo]);
    }
    let count = 2 + 3 * targets.len();
    encode_frame(
        out,
        BROADCAST_ID,
        Instruction::SyncWrite as u8,
        &params[..count],
    )
}

/// A status reply (servo -> host) with the servo's error flags and the bytes read.
pub fn encode_status(out: &mut [u8], id: u8, error: u8, data: &[u8]) -> Result<usize, EncodeError> {
    check_servo_id(id)?;
    encode_frame(out, id, error, data)
}

/// One decoded frame. `code` is the instruction for host -> servo frames and the error flags
/// for servo -> host status frames. The parameters live inline: decoding allocates nothing.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Packet {
    pub id: u8,
    pub code: u8,
    params_len: u8,
    params: [u8; MAX_PARAMS],
}

impl Packet {
    pub fn params(&self) -> &[u8] {
        &self.params[..usize::from(self.params_len)]
    }

    /// Reads a big-endian u16 from the parameters (a 2-byte READ reply).
    pub fn param_u16_be(&self, offset: usize) -> Option<u16> {
        let p = self.params();
        let bytes = p.get(offset..offset + 2)?;
        Some(u16::from_be_bytes([bytes[0], bytes[1]]))
    }
}

impl std::fmt::Debug for Packet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Packet")
            .field("id", &self.id)
            .field("code", &format_args!("{:#04x}", self.code))
            .field("params", &self.params())
            .finish()
    }
}

/// A frame that was recognised by its header but could not be accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum PacketError {
    #[error(
        "bad checksum in frame from id {id}: expected {expected:#04x}, received {received:#04x}"
    )]
    BadChecksum { id: u8, expected: u8, received: u8 },
    #[error("frame from id {id} has length byte {len} (expected at least 2)")]
    BadLength { id: u8, len: u8 },
    #[error("truncated frame: {received} of {expected} bytes arrived")]
    Truncated { received: usize, expected: usize },
}

/// What [`PacketParser::next_frame`] found.
pub type ParseResult = Result<Packet, PacketError>;

/// Parser buffer: room for several maximal frames so a full buffer always holds a decision.
pub const PARSER_CAPACITY: usize = 4 * MAX_FRAME_LEN;

/// Incremental frame parser over a byte stream.
///
/// Feed bytes as they arrive with [`push`](Self::push), then drain frames with
/// [`next_frame`](Self::next_frame). Bytes before a header are skipped and counted
/// ([`discarded_bytes`](Self::discarded_bytes)); after a bad checksum the parser rescans from
/// the byte after the rejected header, so a real frame hidden behind a corrupted or truncated
/// one is still found. A partial frame left when the caller gives up waiting is reported by
/// [`take_truncated`](Self::take_truncated).
pub struct PacketParser {
    buf: [u8; PARSER_CAPACITY],
    start: usize,
    end: usize,
    discarded: u64,
}

impl Default for PacketParser {
    fn default() -> Self {
        Self::new()
    }
}

impl PacketParser {
    pub const fn new() -> Self {
        Self {
            buf: [0; PARSER_CAPACITY],
            start: 0,
            end: 0,
            discarded: 0,
        }
    }

    /// Appends bytes; returns how many were taken. Fewer than `bytes.len()` only when the
    /// buffer is full: drain with `next_frame` and push the rest.
    pub fn push(&mut self, bytes: &[u8]) -> usize {
        if self.end + bytes.len() > self.buf.len() && self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        let n = bytes.len().min(self.buf.len() - self.end);
        self.buf[self.end..self.end + n].copy_from_slice(&bytes[..n]);
        self.end += n;
        n
    }

    /// Bytes buffered but not yet decoded.
    pub fn buffered(&self) -> usize {
        self.end - self.start
    }

    /// Drops everything buffered; returns how many bytes that was.
    pub fn clear(&mut self) -> usize {
        let n = self.buffered();
        self.skip(n);
        n
    }

    /// Total bytes skipped as garbage (outside any frame) since creation.
    pub fn discarded_bytes(&self) -> u64 {
        self.discarded
    }

    fn skip(&mut self, n: usize) {
        self.start += n;
        if self.start == self.end {
            self.start = 0;
            self.end = 0;
        }
    }

    fn discard(&mut self, n: usize) {
        self.discarded += n as u64;
        self.skip(n);
    }

    /// The next complete frame or frame error, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<ParseResult> {
        loop {
            let data = &self.buf[self.start..self.end];
            // Find the header: FF FF followed by a byte that is not FF (an id). A run of FFs
            // is noise or idle line except its last two.
            let Some(pos) = data.iter().position(|&b| b == 0xFF) else {
                let n = data.len();
                self.discard(n);
                return None;
            };
            if pos > 0 {
                self.discard(pos);
                continue;
            }
            if data.len() >= 2 && data[1] != 0xFF {
                self.discard(1);
                continue;
            }
            if data.len() < 3 {
                return None;
            }
            if data[2] == 0xFF {
                self.discard(1);
                continue;
            }
            if data.len() < 4 {
                return None;
            }
            let (id, len) = (data[2], data[3]);
            if len < 2 {
                // Not a frame we can decode: drop the first header byte and rescan.
                self.discard(1);
                return Some(Err(PacketError::BadLength { id, len }));
            }
            let total = 4 + usize::from(len);
            if data.len() < total {
                return None;
            }
            let code = data[4];
            let params = &data[5..total - 1];
            let received = data[total - 1];
            let expected = checksum(id, len, code, params);
            if expected != received {
                self.discard(1);
                return Some(Err(PacketError::BadChecksum {
                    id,
                    expected,
                    received,
                }));
            }
            let mut frame = Packet {
                id,
                code,
                params_len: params.len() as u8,
                params: [0; MAX_PARAMS],
            };
            frame.params[..params.len()].copy_from_slice(params);
            self.skip(total);
            return Some(Ok(frame));
        }
    }

    /// Clears the buffer. Returns a `Truncated` error when it held the beginning of a frame
    /// (a header and possibly more), so a caller that timed out can count it; other leftover
    /// bytes are counted as discarded garbage.
    pub fn take_truncated(&mut self) -> Option<PacketError> {
        let data = &self.buf[self.start..self.end];
        let result = match data {
            [0xFF, 0xFF, id, len, ..] if *id != 0xFF => Some(PacketError::Truncated {
                received: data.len(),
                expected: 4 + usize::from(*len),
            }),
            [0xFF, 0xFF, ..] | [0xFF] => Some(PacketError::Truncated {
                received: data.len(),
                expected: 6,
            }),
            _ => None,
        };
        if result.is_none() {
            self.discarded += data.len() as u64;
        }
        self.start = 0;
        self.end = 0;
        result
    }
}

/// Why a status reply could not be used as the answer to a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum ReplyError {
    #[error("reply from id {received}, expected id {expected}")]
    WrongId { expected: u8, received: u8 },
    #[error("reply from id {id} carries {received} parameter bytes, expected {expected}")]
    WrongParamCount {
        id: u8,
        expected: usize,
        received: usize,
    },
    #[error("servo {id} reports error flags {flags:#04x}")]
    ServoError { id: u8, flags: u8 },
    #[error("servo {id} reports position {value}, outside 0..={POSITION_MAX}")]
    PositionOutOfRange { id: u8, value: u16 },
}

/// Interprets a status frame as the reply to a 2-byte present-position READ of `expected_id`.
pub fn decode_position_reply(frame: &Packet, expected_id: u8) -> Result<u16, ReplyError> {
    if frame.id != expected_id {
        return Err(ReplyError::WrongId {
            expected: expected_id,
            received: frame.id,
        });
    }
    if frame.code != 0 {
        return Err(ReplyError::ServoError {
            id: frame.id,
            flags: frame.code,
        });
    }
    let value = frame
        .param_u16_be(0)
        .filter(|_| frame.params().len() == 2)
        .ok_or(ReplyError::WrongParamCount {
            id: frame.id,
            expected: 2,
            received: frame.params().len(),
        })?;
    if value > POSITION_MAX {
        return Err(ReplyError::PositionOutOfRange {
            id: frame.id,
            value,
        });
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn parse_all(bytes: &[u8]) -> Vec<ParseResult> {
        let mut parser = PacketParser::new();
        let mut out = Vec::new();
        let mut rest = bytes;
        while !rest.is_empty() {
            let n = parser.push(rest);
            rest = &rest[n..];
            while let Some(r) = parser.next_frame() {
                out.push(r);
            }
        }
        while let Some(r) = parser.next_frame() {
            out.push(r);
        }
        out
    }

    #[test]
    fn read_present_position_matches_the_datasheet_example() {
        // FF FF 01 04 02 38 02 ~(01+04+02+38+02)=~0x41=0xBE
        let mut buf = [0u8; 16];
        let n = encode_read_present_position(&mut buf, 1).unwrap();
        assert_eq!(&buf[..n], &[0xFF, 0xFF, 0x01, 0x04, 0x02, 0x38, 0x02, 0xBE]);
    }

    #[test]
    fn write_goal_position_is_big_endian() {
        let mut buf = [0u8; 16];
        let n = encode_write_goal_position(&mut buf, 2, 0x0123).unwrap();
        let sum: u32 = 2 + 5 + 3 + 0x2A + 0x01 + 0x23;
        assert_eq!(
            &buf[..n],
            &[0xFF, 0xFF, 0x02, 0x05, 0x03, 0x2A, 0x01, 0x23, !(sum as u8)]
        );
    }

    #[test]
    fn sync_write_lists_each_servo() {
        let mut buf = [0u8; 32];
        let n = encode_sync_write_goal_positions(&mut buf, &[(1, 512), (2, 1023)]).unwrap();
        let frame = match parse_all(&buf[..n]).as_slice() {
            [Ok(f)] => *f,
            other => panic!("expected one frame, got {other:?}"),
        };
        assert_eq!(frame.id, BROADCAST_ID);
        assert_eq!(frame.code, Instruction::SyncWrite as u8);
        assert_eq!(frame.params(), &[0x2A, 2, 1, 0x02, 0x00, 2, 0x03, 0xFF]);
    }

    #[test]
    fn encoders_reject_bad_input_without_panicking() {
        let mut small = [0u8; 5];
        assert_eq!(
            encode_ping(&mut small, 1),
            Err(EncodeError::BufferTooSmall {
                needed: 6,
                available: 5
            })
        );
        let mut buf = [0u8; 16];
        assert_eq!(
            encode_write_goal_position(&mut buf, 1, 1024),
            Err(EncodeError::PositionOutOfRange { value: 1024 })
        );
        assert_eq!(
            encode_read(&mut buf, BROADCAST_ID, 0x38, 2),
            Err(EncodeError::InvalidId { id: BROADCAST_ID })
        );
        let too_many = [(1u8, 0u16); MAX_SYNC_POSITIONS + 1];
        let mut big = [0u8; 512];
        assert!(matches!(
            encode_sync_write_goal_positions(&mut big, &too_many),
            Err(EncodeError::TooManyParams { .. })
        ));
    }

    #[test]
    fn bad_checksum_is_reported_and_the_next_frame_still_parses() {
        let mut buf = [0u8; 32];
        let n = encode_status(&mut buf, 1, 0, &[0x01, 0xF4]).unwrap();
        let m = encode_status(&mut buf[n..], 2, 0, &[0x02, 0x00]).unwrap();
        buf[n - 1] ^= 0x55;
        let results = parse_all(&buf[..n + m]);
        assert!(matches!(
            results[0],
            Err(PacketError::BadChecksum { id: 1, .. })
        ));
        let good: Vec<_> = results.iter().filter_map(|r| r.ok()).collect();
        assert_eq!(good.len(), 1);
        assert_eq!(good[0].id, 2);
        assert_eq!(good[0].param_u16_be(0), Some(0x0200));
    }

    #[test]
    fn garbage_before_a_frame_is_skipped_and_counted() {
        let mut buf = [0u8; 32];
        let garbage = [0x00, 0x13, 0xFF, 0x42, 0xFF];
        buf[..5].copy_from_slice(&garbage);
        let n = encode_status(&mut buf[5..], 3, 0, &[0x00, 0x10]).unwrap();
        let mut parser = PacketParser::new();
        parser.push(&buf[..5 + n]);
        let frame = parser.next_frame().unwrap().unwrap();
        assert_eq!(frame.id, 3);
        assert!(parser.next_frame().is_none());
        assert_eq!(parser.discarded_bytes(), 5);
    }

    #[test]
    fn truncated_frame_is_reported_on_take() {
        let mut buf = [0u8; 16];
        let n = encode_status(&mut buf, 1, 0, &[0x01, 0x00]).unwrap();
        let mut parser = PacketParser::new();
        parser.push(&buf[..n - 2]);
        assert!(parser.next_frame().is_none());
        assert_eq!(
            parser.take_truncated(),
            Some(PacketError::Truncated {
                received: n - 2,
                expected: n
            })
        );
        assert_eq!(parser.buffered(), 0);
        assert_eq!(parser.take_truncated(), None);
    }

    #[test]
    fn truncated_frame_followed_by_a_good_one_yields_the_good_one() {
        let mut buf = [0u8; 32];
        let n = encode_status(&mut buf, 1, 0, &[0x01, 0x00]).unwrap();
        // Keep only the first 5 bytes of the first frame, then a full second frame.
        let m = encode_status(&mut buf[5..], 2, 0, &[0x02, 0x22]).unwrap();
        let _ = n;
        let results = parse_all(&buf[..5 + m]);
        let good: Vec<_> = results.iter().filter_map(|r| r.ok()).collect();
        assert_eq!(good.len(), 1, "{results:?}");
        assert_eq!(good[0].id, 2);
        assert_eq!(good[0].param_u16_be(0), Some(0x0222));
    }

    #[test]
    fn length_below_two_is_rejected() {
        let results = parse_all(&[0xFF, 0xFF, 0x01, 0x01, 0x00, 0x00]);
        assert!(matches!(
            results[0],
            Err(PacketError::BadLength { id: 1, len: 1 })
        ));
    }

    #[test]
    fn position_reply_checks_id_flags_and_length() {
        let mut buf = [0u8; 16];
        let frame_of = |buf: &mut [u8], id, err, params: &[u8]| {
            let n = encode_status(buf, id, err, params).unwrap();
            let mut p = PacketParser::new();
            p.push(&buf[..n]);
            p.next_frame().unwrap().unwrap()
        };
        let ok = frame_of(&mut buf, 1, 0, &[0x01, 0xFF]);
        assert_eq!(decode_position_reply(&ok, 1), Ok(0x01FF));
        assert_eq!(
            decode_position_reply(&ok, 2),
            Err(ReplyError::WrongId {
                expected: 2,
                received: 1
            })
        );
        let flagged = frame_of(&mut buf, 1, 0x20, &[0x01, 0xFF]);
        assert_eq!(
            decode_position_reply(&flagged, 1),
            Err(ReplyError::ServoError { id: 1, flags: 0x20 })
        );
        let short = frame_of(&mut buf, 1, 0, &[0x01]);
        assert!(matches!(
            decode_position_reply(&short, 1),
            Err(ReplyError::WrongParamCount { received: 1, .. })
        ));
        let high = frame_of(&mut buf, 1, 0, &[0x04, 0x00]);
        assert_eq!(
            decode_position_reply(&high, 1),
            Err(ReplyError::PositionOutOfRange { id: 1, value: 1024 })
        );
    }

    proptest! {
        #[test]
        fn any_frame_round_trips(
            id in 0u8..=MAX_SERVO_ID,
            code: u8,
            params in proptest::collection::vec(any::<u8>(), 0..=MAX_PARAMS),
        ) {
            let mut buf = [0u8; MAX_FRAME_LEN];
            let n = encode_frame(&mut buf, id, code, &params).unwrap();
            prop_assert_eq!(n, frame_len(params.len()));
            let results = parse_all(&buf[..n]);
            prop_assert_eq!(results.len(), 1);
            let frame = results[0].unwrap();
            prop_assert_eq!(frame.id, id);
            prop_assert_eq!(frame.code, code);
            prop_assert_eq!(frame.params(), &params[..]);
        }

        #[test]
        fn frames_survive_garbage_and_arbitrary_chunking(
            garbage in proptest::collection::vec(0u8..0xFF, 0..40),
            positions in proptest::collection::vec((0u8..=MAX_SERVO_ID, 0u16..=POSITION_MAX), 1..6),
            chunk in 1usize..17,
        ) {
            // Garbage without 0xFF cannot fake a header, so every frame must come out.
            let mut stream = garbage.clone();
            let mut buf = [0u8; 16];
            for &(id, pos) in &positions {
                let n = encode_status(&mut buf, id, 0, &pos.to_be_bytes()).unwrap();
                stream.extend_from_slice(&buf[..n]);
            }
            let mut parser = PacketParser::new();
            let mut decoded = Vec::new();
            for piece in stream.chunks(chunk) {
                prop_assert_eq!(parser.push(piece), piece.len());
                while let Some(r) = parser.next_frame() {
                    let frame = r.unwrap();
                    decoded.push((frame.id, decode_position_reply(&frame, frame.id).unwrap()));
                }
            }
            prop_assert_eq!(decoded, positions);
            prop_assert_eq!(parser.discarded_bytes(), garbage.len() as u64);
        }

        #[test]
        fn arbitrary_bytes_never_panic_and_never_stall(
            bytes in proptest::collection::vec(any::<u8>(), 0..2000),
        ) {
            let mut parser = PacketParser::new();
            let mut rest = &bytes[..];
            while !rest.is_empty() {
                let n = parser.push(rest);
                rest = &rest[n..];
                let mut guard = 0;
                while parser.next_frame().is_some() {
                    guard += 1;
                    prop_assert!(guard <= 2 * PARSER_CAPACITY);
                }
                // After draining, a full buffer would mean the parser is stuck.
                prop_assert!(parser.buffered() < MAX_FRAME_LEN);
            }
            let _ = parser.take_truncated();
            prop_assert_eq!(parser.buffered(), 0);
        }

        #[test]
        fn sync_write_round_trips(
            targets in proptest::collection::vec((0u8..=MAX_SERVO_ID, 0u16..=POSITION_MAX), 0..=8),
        ) {
            let mut buf = [0u8; 64];
            let n = encode_sync_write_goal_positions(&mut buf, &targets).unwrap();
            let results = parse_all(&buf[..n]);
            let frame = results[0].unwrap();
            let params = frame.params();
            prop_assert_eq!(params[0], GOAL_POSITION);
            prop_assert_eq!(params[1], 2);
            let decoded: Vec<(u8, u16)> = params[2..]
                .chunks(3)
                .map(|c| (c[0], u16::from_be_bytes([c[1], c[2]])))
                .collect();
            prop_assert_eq!(decoded, targets);
        }
    }
}
