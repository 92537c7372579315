//! The byte transports under the MAVLink link, opened from a `[flight] connection`: UDP
//! (`udpin` learns its peer from the datagrams it hears, `udpout` sends to a fixed address) and
//! a serial port (PX4's TELEM2).
//!
//! Each transport splits into a [`PortReader`] that the rx thread owns and a [`PortWriter`]
//! that the tx thread uses. Reads wait at most the given timeout and then return `WouldBlock`
//! or `TimedOut`, so the rx thread can look at its stop flag; any other error is the port's.

use std::io::{self, Read};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serialport::{DataBits, FlowControl, Parity, StopBits, TTYPort};

use super::config::ConnectionSpec;

/// Where a `udpin` socket replies: whoever sent the last datagram.
type LearnedPeer = Arc<Mutex<Option<SocketAddr>>>;

/// The read half: bytes from PX4.
pub enum PortReader {
    Udp {
        socket: UdpSocket,
        /// Set for `udpin`: every datagram's sender becomes the reply address.
        learn: Option<LearnedPeer>,
    },
    Serial(TTYPort),
}

/// The write half: bytes to PX4.
pub enum PortWriter {
    Udp {
        socket: UdpSocket,
        peer: LearnedPeer,
    },
    Serial(TTYPort),
}

/// Opens `spec`; reads wait at most `read_timeout`.
pub fn open(spec: &ConnectionSpec, read_timeout: Duration) -> io::Result<(PortReader, PortWriter)> {
    match spec {
        ConnectionSpec::UdpIn { address } => {
            let socket = UdpSocket::bind(address)?;
            socket.set_read_timeout(Some(read_timeout))?;
            let peer = LearnedPeer::default();
            let reader = PortReader::Udp {
                socket: socket.try_clone()?,
                learn: Some(peer.clone()),
            };
            Ok((reader, PortWriter::Udp { socket, peer }))
        }
        ConnectionSpec::UdpOut { address } => {
            let target = address.to_socket_addrs()?.next().ok_or_else(|| {
                io::Error::new(io::ErrorKind::NotFound, format!("{address} has no address"))
            })?;
            let any: SocketAddr = if target.is_ipv4() {
                ([0, 0, 0, 0], 0).into()
            } else {
                (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
            };
            let socket = UdpSocket::bind(any)?;
            socket.set_read_timeout(Some(read_timeout))?;
            let reader = PortReader::Udp {
                socket: socket.try_clone()?,
                learn: None,
            };
            let peer = Arc::new(Mutex::new(Some(target)));
            Ok((reader, PortWriter::Udp { socket, peer }))
        }
        ConnectionSpec::Serial { path, baud } => {
            let port = serialport::new(path, *baud)
                .data_bits(DataBits::Eight)
                .parity(Parity::None)
                .stop_bits(StopBits::One)
                .flow_control(FlowControl::None)
                .timeout(read_timeout)
                .open_native()
                .map_err(io::Error::from)?;
            let writer = port.try_clone_native().map_err(io::Error::from)?;
            Ok((PortReader::Serial(port), PortWriter::Serial(writer)))
        }
    }
}

impl Read for PortReader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Self::Udp { socket, learn } => {
                let (len, from) = socket.recv_from(buf)?;
                if let Some(peer) = learn {
                    *crate::bus::lock(peer) = Some(from);
                }
                Ok(len)
            }
            Self::Serial(port) => port.read(buf),
        }
    }
}

impl PortWriter {
    /// Writes one whole frame. `Ok(false)`: not sent, because a `udpin` socket has heard no
    /// peer yet.
    pub fn write_frame(&mut self, frame: &[u8]) -> io::Result<bool> {
        match self {
            Self::Udp { socket, peer } => {
                let Some(to) = *crate::bus::lock(peer) else {
                    return Ok(false);
                };
                let sent = socket.send_to(frame, to)?;
                if sent == frame.len() {
                    Ok(true)
                } else {
                    Err(io::ErrorKind::WriteZero.into())
                }
            }
            Self::Serial(port) => {
                io::Write::write_all(port, frame)?;
                Ok(true)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TIMEOUT: Duration = Duration::from_millis(50);

    #[test]
    fn udpin_replies_to_whoever_spoke_last_and_is_silent_before() {
        let spec = ConnectionSpec::UdpIn {
            address: "127.0.0.1:0".into(),
        };
        let (mut reader, mut writer) = open(&spec, TIMEOUT).unwrap();
        let PortReader::Udp { socket, .. } = &reader else {
            unreachable!()
        };
        let port = socket.local_addr().unwrap();
        assert!(!writer.write_frame(b"early").unwrap(), "no peer yet");

        let px4 = UdpSocket::bind("127.0.0.1:0").unwrap();
        px4.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        px4.send_to(b"hello", port).unwrap();
        let mut buf = [0u8; 16];
        assert_eq!(reader.read(&mut buf).unwrap(), 5);
        assert!(writer.write_frame(b"reply").unwrap());
        let (len, _) = px4.recv_from(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"reply");

        let quiet = reader.read(&mut buf).unwrap_err();
        assert!(
            matches!(
                quiet.kind(),
                io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
            ),
            "{quiet:?}"
        );
    }

    #[test]
    fn udpout_sends_to_its_address_and_reads_the_answer() {
        let px4 = UdpSocket::bind("127.0.0.1:0").unwrap();
        px4.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let spec = ConnectionSpec::UdpOut {
            address: px4.local_addr().unwrap().to_string(),
        };
        let (mut reader, mut writer) = open(&spec, TIMEOUT).unwrap();
        assert!(writer.write_frame(b"setpoint").unwrap());
        let mut buf = [0u8; 16];
        let (len, from) = px4.recv_from(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"setpoint");
        px4.send_to(b"ack", from).unwrap();
        assert_eq!(reader.read(&mut buf).unwrap(), 3);
    }

    #[test]
    fn a_missing_serial_port_fails_to_open_naming_the_cause() {
        let spec = ConnectionSpec::Serial {
            path: "/dev/gazepilot-no-such-port".into(),
            baud: 921_600,
        };
        let error = open(&spec, TIMEOUT).err().expect("no such port");
        assert_eq!(error.kind(), io::ErrorKind::NotFound, "{error}");
    }
}
