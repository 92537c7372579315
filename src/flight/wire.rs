//! MAVLink frames in and out of the link: the encoder numbers (and, with a key, signs) what we
//! send; the decoder finds frames in PX4's bytes, checks their signatures and parses them.
//!
//! With signing on, an incoming frame that is unsigned, signed with another key or replayed is
//! dropped and reported as a [`Rejection`], so the link can count it; without a key every
//! CRC-valid frame is taken, MAVLink 1 and 2 alike (PX4 talks MAVLink 1 until it hears 2).

use std::io::Read;
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkReader, Message};

use super::signing::{Rejection, Signer, Verifier};

/// Serialises outgoing messages as MAVLink 2 frames.
#[derive(Debug)]
pub struct Encoder {
    header: MavHeader,
    signer: Option<Signer>,
}

impl Encoder {
    pub fn new(system_id: u8, component_id: u8, signer: Option<Signer>) -> Self {
        Self {
            header: MavHeader {
                system_id: u32::from(system_id),
                component_id,
                sequence: 0,
            },
            signer,
        }
    }

    /// The next frame for `message`, signed at calendar time `unix_now` when a key is set.
    pub fn encode(&mut self, message: &MavMessage, unix_now: Duration) -> MAVLinkV2MessageRaw {
        let mut frame = MAVLinkV2MessageRaw::new();
        match &mut self.signer {
            Some(signer) => {
                frame.serialize_message_for_signing(self.header, message);
                signer.sign(&mut frame, unix_now);
            }
            None => frame.serialize_message(self.header, message),
        }
        self.header.sequence = self.header.sequence.wrapping_add(1);
        frame
    }
}

/// One frame out of the byte stream.
// Returned once per frame and matched at once: boxing the message would allocate per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Received {
    Message(MavHeader, MavMessage),
    /// Dropped by the signature check.
    Rejected(Rejection),
}

/// Finds, checks and parses frames in a byte stream.
pub struct Decoder<R> {
    reader: MavlinkReader<R>,
    verifier: Option<Verifier>,
}

impl<R: Read> Decoder<R> {
    pub fn new(source: R, verifier: Option<Verifier>) -> Self {
        Self {
            reader: MavlinkReader::new(source),
            verifier,
        }
    }

    /// Reads from a new source (a reopened port), keeping the streams' signing timestamps so
    /// that a replay stays a replay.
    pub fn replace_source(&mut self, source: R) {
        self.reader = MavlinkReader::new(source);
    }

    /// The next CRC-valid frame. Errors are the source's (`Io`, including its timeouts) or a
    /// frame of a message this dialect cannot parse (`Parse`).
    pub fn next(&mut self, unix_now: Duration) -> Result<Received, MessageReadError> {
        let frame = self.reader.read_any_raw_message::<MavMessage>()?;
        if let Some(verifier) = &mut self.verifier {
            if let Err(rejection) = verifier.check(&frame, unix_now) {
                return Ok(Received::Rejected(rejection));
            }
        }
        let header = MavHeader {
            system_id: frame.system_id(),
            component_id: frame.component_id(),
            sequence: frame.sequence(),
        };
        let message = MavMessage::parse(frame.version(), frame.message_id(), frame.payload())?;
        Ok(Received::Message(header, message))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::signing::SigningKey;
    use mavlink::dialects::common::{MavMessage as M, HEARTBEAT_DATA};

    const NOW: Duration = Duration::from_secs(1_767_225_600);

    fn heartbeat() -> M {
        M::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 42,
            ..HEARTBEAT_DATA::default()
        })
    }

    fn encoder(key: Option<[u8; 32]>) -> Encoder {
        Encoder::new(1, 1, key.map(|k| Signer::new(SigningKey::new(k), 0)))
    }

    fn decode_all(bytes: &[u8], verifier: Option<Verifier>) -> Vec<Received> {
        let mut decoder = Decoder::new(bytes, verifier);
        std::iter::from_fn(|| decoder.next(NOW).ok()).collect()
    }

    #[test]
    fn frames_are_numbered_and_parse_back_with_their_header() {
        let mut out = encoder(None);
        let mut bytes = Vec::new();
        for _ in 0..3 {
            bytes.extend_from_slice(out.encode(&heartbeat(), NOW).raw_bytes());
        }
        let received = decode_all(&bytes, None);
        let sequences: Vec<u8> = received
            .iter()
            .map(|r| match r {
                Received::Message(header, M::HEARTBEAT(data)) => {
                    assert_eq!((header.system_id, data.custom_mode), (1, 42));
                    header.sequence
                }
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(sequences, [0, 1, 2]);
    }

    #[test]
    fn with_a_key_only_frames_signed_with_it_get_through() {
        let key = [9; 32];
        let mut bytes = Vec::new();
        bytes.extend_from_slice(encoder(Some(key)).encode(&heartbeat(), NOW).raw_bytes());
        bytes.extend_from_slice(encoder(None).encode(&heartbeat(), NOW).raw_bytes());
        bytes.extend_from_slice(encoder(Some([1; 32])).encode(&heartbeat(), NOW).raw_bytes());
        let verifier = Verifier::new(SigningKey::new(key));
        let received = decode_all(&bytes, Some(verifier));
        assert!(matches!(received[0], Received::Message(_, M::HEARTBEAT(_))));
        assert!(matches!(
            received[1],
            Received::Rejected(Rejection::Unsigned)
        ));
        assert!(matches!(
            received[2],
            Received::Rejected(Rejection::BadSignature)
        ));
        assert_eq!(received.len(), 3);

        // Without a key, signed frames are taken like any other.
        let everything = decode_all(&bytes, None);
        assert!(everything
            .iter()
            .all(|r| matches!(r, Received::Message(_, M::HEARTBEAT(_)))));
    }
}
