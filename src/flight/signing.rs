//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>): the key, the
//! signer of outgoing frames and the checker of incoming ones.
//!
//! A signature is the first 48 bits of SHA-256 over the secret key and the frame (header,
//! payload, CRC, link id and timestamp). The timestamp counts 10 us units since
//! 2015-01-01T00:00:00Z and never repeats on a stream; a receiver rejects a frame whose
//! timestamp is not newer than the last one it accepted on the same stream (link id, system,
//! component), and a new stream more than a minute behind its own time. The time comes from
//! the injected clock's calendar ([`crate::time::Clock::unix_now`]).

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use mavlink::consts::v2::{IFLAG_SIGNED, SIGNATURE_VALUE_SIZE};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw};

/// 2015-01-01T00:00:00Z in seconds since the Unix epoch: the signing timestamps' origin.
const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// How far (in 10 us units) a new stream may lag behind our time: one minute, as the spec says.
const NEW_STREAM_MAX_LAG: u64 = 60 * 100_000;
/// Timestamps are 48 bits on the wire.
const TIMESTAMP_MASK: u64 = (1 << 48) - 1;

/// The 32-byte secret shared with PX4 (and the ground station).
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

/// Why a key file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("cannot read the MAVLink signing key {path:?}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the MAVLink signing key {path:?} {found}; expected 32 raw bytes or 64 hex digits")]
    Format { path: PathBuf, found: String },
}

impl SigningKey {
    pub fn new(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    /// Reads a key file: 32 raw bytes (`head -c 32 /dev/urandom`) or 64 hex digits, with
    /// surrounding whitespace allowed.
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        let bytes = std::fs::read(path).map_err(|source| KeyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        warn_if_others_can_read(path);
        Self::parse(&bytes).map_err(|found| KeyError::Format {
            path: path.to_path_buf(),
            found,
        })
    }

    /// Parses a key file's contents; the error says what was found instead.
    pub fn parse(bytes: &[u8]) -> Result<Self, String> {
        if let Ok(raw) = <[u8; 32]>::try_from(bytes) {
            return Ok(Self(raw));
        }
        let text = bytes.trim_ascii();
        if text.len() == 64 && text.iter().all(u8::is_ascii_hexdigit) {
            let mut key = [0u8; 32];
            for (byte, pair) in key.iter_mut().zip(text.chunks_exact(2)) {
                let pair = std::str::from_utf8(pair).expect("hex digits are ASCII");
                *byte = u8::from_str_radix(pair, 16).expect("checked hex digits");
            }
            return Ok(Self(key));
        }
        Err(if text.iter().all(u8::is_ascii_hexdigit) {
            format!("holds {} hex digits", text.len())
        } else {
            format!("holds {} bytes", bytes.len())
        })
    }
}

/// A key that others can read is a key others can sign with, as for an SSH key.
fn warn_if_others_can_read(path: &Path) {
    use std::os::unix::fs::PermissionsExt;
    if let Ok(metadata) = std::fs::metadata(path) {
        let mode = metadata.permissions().mode();
        if mode & 0o077 != 0 {
            tracing::warn!(
                path = %path.display(),
                mode = format!("{:o}", mode & 0o777),
                "the MAVLink signing key is readable by other users: chmod 600 it"
            );
        }
    }
}

/// The key never shows in logs or error messages.
impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

/// A signing timestamp for calendar time `unix` (since the Unix epoch).
pub fn timestamp_at(unix: Duration) -> u64 {
    let since_epoch = unix.saturating_sub(Duration::from_secs(SIGNING_EPOCH_UNIX_S));
    (since_epoch.as_micros() / 10) as u64 & TIMESTAMP_MASK
}

fn signature(key: &SigningKey, frame: &MAVLinkV2MessageRaw) -> [u8; SIGNATURE_VALUE_SIZE] {
    let mut value = [0u8; SIGNATURE_VALUE_SIZE];
    frame.calculate_signature(&key.0, &mut value);
    value
}

/// Signs outgoing frames on one link.
#[derive(Debug)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    /// The last timestamp used: the next one is always later.
    last: u64,
}

impl Signer {
    pub fn new(key: SigningKey, link_id: u8) -> Self {
        Self {
            key,
            link_id,
            last: 0,
        }
    }

    /// Fills in the link id, the timestamp and the signature of a frame serialised with
    /// `serialize_message_for_signing`. Two frames in the same 10 us get consecutive stamps.
    pub fn sign(&mut self, frame: &mut MAVLinkV2MessageRaw, unix_now: Duration) {
        debug_assert!(frame.incompatibility_flags() & IFLAG_SIGNED != 0);
        let stamp = timestamp_at(unix_now).max(self.last + 1) & TIMESTAMP_MASK;
        self.last = stamp;
        *frame.signature_link_id_mut() = self.link_id;
        frame
            .signature_timestamp_bytes_mut()
            .copy_from_slice(&stamp.to_le_bytes()[..6]);
        let value = signature(&self.key, frame);
        frame.signature_value_mut().copy_from_slice(&value);
    }
}

/// Why an incoming frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// No signature (MAVLink 1, or MAVLink 2 without the signed flag).
    Unsigned,
    /// A signature that this key did not make: another key, or altered bytes.
    BadSignature,
    /// A valid signature with a timestamp already seen on its stream, or a new stream
    /// more than a minute old: a replay.
    Replayed,
}

/// Checks incoming frames on one link.
#[derive(Debug)]
pub struct Verifier {
    key: SigningKey,
    /// The newest accepted timestamp of each stream (link id, system, component).
    streams: HashMap<(u8, u32, u8), u64>,
    /// The newest timestamp accepted on any stream.
    newest: u64,
}

impl Verifier {
    pub fn new(key: SigningKey) -> Self {
        Self {
            key,
            streams: HashMap::new(),
            newest: 0,
        }
    }

    /// Accepts a frame signed with our key and newer than its stream's last one.
    pub fn check(
        &mut self,
        frame: &MAVLinkMessageRaw,
        unix_now: Duration,
    ) -> Result<(), Rejection> {
        let MAVLinkMessageRaw::V2(frame) = frame else {
            return Err(Rejection::Unsigned);
        };
        if frame.incompatibility_flags() & IFLAG_SIGNED == 0 {
            return Err(Rejection::Unsigned);
        }
        if signature(&self.key, frame) != frame.signature_value() {
            return Err(Rejection::BadSignature);
        }
        let stamp = frame.signature_timestamp();
        let stream = (
            frame.signature_link_id(),
            frame.system_id(),
            frame.component_id(),
        );
        let fresh = match self.streams.get(&stream) {
            Some(&last) => stamp > last,
            None => {
                let local = self.newest.max(timestamp_at(unix_now));
                stamp + NEW_STREAM_MAX_LAG >= local
            }
        };
        if !fresh {
            return Err(Rejection::Replayed);
        }
        self.streams.insert(stream, stamp);
        self.newest = self.newest.max(stamp);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavMessage, HEARTBEAT_DATA};
    use mavlink::MavHeader;

    const KEY: [u8; 32] = [7; 32];
    /// 2026-01-01, in Unix time.
    const NOW: Duration = Duration::from_secs(1_767_225_600);

    fn signed_heartbeat(signer: &mut Signer, system_id: u32, now: Duration) -> MAVLinkMessageRaw {
        let mut frame = MAVLinkV2MessageRaw::new();
        let header = MavHeader {
            system_id,
            component_id: 1,
            sequence: 0,
        };
        frame.serialize_message_for_signing(
            header,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        signer.sign(&mut frame, now);
        MAVLinkMessageRaw::V2(frame)
    }

    #[test]
    fn key_files_hold_raw_bytes_or_hex_and_bad_ones_say_what_they_hold() {
        assert_eq!(SigningKey::parse(&KEY).unwrap(), SigningKey(KEY));
        let hex = format!("{}\n", "07".repeat(32));
        assert_eq!(SigningKey::parse(hex.as_bytes()).unwrap(), SigningKey(KEY));
        assert_eq!(
            SigningKey::parse(b"0707").unwrap_err(),
            "holds 4 hex digits"
        );
        assert_eq!(SigningKey::parse(&[1; 31]).unwrap_err(), "holds 31 bytes");
        let missing = SigningKey::from_file(Path::new("/nonexistent/mavlink.key")).unwrap_err();
        assert!(
            missing.to_string().contains("/nonexistent/mavlink.key"),
            "{missing}"
        );
        assert_eq!(format!("{:?}", SigningKey(KEY)), "SigningKey(..)");
    }

    #[test]
    fn timestamps_count_ten_microseconds_since_2015() {
        assert_eq!(timestamp_at(Duration::from_secs(SIGNING_EPOCH_UNIX_S)), 0);
        let one_second_later = Duration::from_secs(SIGNING_EPOCH_UNIX_S + 1);
        assert_eq!(timestamp_at(one_second_later), 100_000);
        assert_eq!(timestamp_at(Duration::ZERO), 0);
    }

    #[test]
    fn our_signature_passes_and_every_tampering_fails() {
        let mut signer = Signer::new(SigningKey(KEY), 3);
        let mut verifier = Verifier::new(SigningKey(KEY));
        let frame = signed_heartbeat(&mut signer, 1, NOW);
        let MAVLinkMessageRaw::V2(v2) = &frame else {
            unreachable!()
        };
        assert_eq!(v2.signature_link_id(), 3);
        assert_eq!(v2.signature_timestamp(), timestamp_at(NOW));
        assert_eq!(verifier.check(&frame, NOW), Ok(()));

        let mut other_key = Verifier::new(SigningKey([8; 32]));
        let next = signed_heartbeat(&mut signer, 1, NOW);
        assert_eq!(other_key.check(&next, NOW), Err(Rejection::BadSignature));

        let MAVLinkMessageRaw::V2(mut altered) = signed_heartbeat(&mut signer, 1, NOW) else {
            unreachable!()
        };
        altered.signature_value_mut()[0] ^= 1;
        let altered = MAVLinkMessageRaw::V2(altered);
        assert_eq!(verifier.check(&altered, NOW), Err(Rejection::BadSignature));

        let mut unsigned = MAVLinkV2MessageRaw::new();
        unsigned.serialize_message(
            MavHeader::default(),
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        let unsigned = MAVLinkMessageRaw::V2(unsigned);
        assert_eq!(verifier.check(&unsigned, NOW), Err(Rejection::Unsigned));
    }

    #[test]
    fn a_frame_seen_before_or_a_stale_new_stream_is_a_replay() {
        let mut signer = Signer::new(SigningKey(KEY), 0);
        let mut verifier = Verifier::new(SigningKey(KEY));
        let first = signed_heartbeat(&mut signer, 1, NOW);
        // Same 10 us: the signer still moves the stamp on.
        let second = signed_heartbeat(&mut signer, 1, NOW);
        assert_eq!(verifier.check(&first, NOW), Ok(()));
        assert_eq!(verifier.check(&second, NOW), Ok(()));
        assert_eq!(verifier.check(&first, NOW), Err(Rejection::Replayed));
        assert_eq!(verifier.check(&second, NOW), Err(Rejection::Replayed));

        // A stream we never heard, two minutes behind us: recorded and played back.
        let mut old_signer = Signer::new(SigningKey(KEY), 0);
        let old = signed_heartbeat(&mut old_signer, 2, NOW - Duration::from_secs(120));
        assert_eq!(verifier.check(&old, NOW), Err(Rejection::Replayed));
        // Half a minute behind is clock skew, not a replay.
        let skewed = signed_heartbeat(&mut old_signer, 3, NOW - Duration::from_secs(30));
        assert_eq!(verifier.check(&skewed, NOW), Ok(()));
    }
}
