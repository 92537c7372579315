//! When a datagram really arrived: the kernel's receive timestamp (`SO_TIMESTAMPNS`).
//!
//! The simulated PX4 reads its socket once per sim step, so the time it reads a setpoint is not
//! the time the setpoint arrived: a step late or a loop that stalls would show as a gap the
//! runtime never left. The kernel stamps each datagram as it is queued, whoever reads it later
//! (once the stamping it turns on lazily is running, a moment after the first request).

use std::io;
use std::mem::{size_of, zeroed};
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::{Duration, SystemTime};

/// Asks the kernel to stamp every datagram `socket` receives. Linux has it; an emulator may
/// refuse it (ENOPROTOOPT).
pub fn enable(socket: &UdpSocket) -> io::Result<()> {
    let on: libc::c_int = 1;
    // SAFETY: a valid socket descriptor and a pointer to an int of the size passed.
    let rc = unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_TIMESTAMPNS,
            std::ptr::from_ref(&on).cast(),
            size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// One datagram received from an IPv4 peer.
pub struct Received {
    pub len: usize,
    pub from: SocketAddr,
    /// The kernel's stamp (wall-clock time); `None` when stamping is off.
    pub arrived: Option<SystemTime>,
}

/// `recv_from` that also returns the kernel's receive timestamp, when [`enable`] was called.
pub fn recv_stamped(socket: &UdpSocket, buffer: &mut [u8]) -> io::Result<Received> {
    // SAFETY: all-zero is a valid value of these plain C structs.
    let mut from: libc::sockaddr_in = unsafe { zeroed() };
    // Room for one timespec control message, aligned as cmsghdr needs.
    let mut control = [0u64; 8];
    let mut iov = libc::iovec {
        iov_base: buffer.as_mut_ptr().cast(),
        iov_len: buffer.len(),
    };
    // SAFETY: as above.
    let mut header: libc::msghdr = unsafe { zeroed() };
    header.msg_name = std::ptr::from_mut(&mut from).cast();
    header.msg_namelen = size_of::<libc::sockaddr_in>() as libc::socklen_t;
    header.msg_iov = &mut iov;
    header.msg_iovlen = 1;
    header.msg_control = control.as_mut_ptr().cast();
    header.msg_controllen = size_of_val(&control) as _;
    // SAFETY: every pointer in `header` points at live memory of the length it states.
    let len = unsafe { libc::recvmsg(socket.as_raw_fd(), &mut header, 0) };
    if len < 0 {
        return Err(io::Error::last_os_error());
    }
    if i32::from(from.sin_family) != libc::AF_INET {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            "a datagram from a non-IPv4 peer",
        ));
    }
    let from = SocketAddr::V4(SocketAddrV4::new(
        Ipv4Addr::from(u32::from_be(from.sin_addr.s_addr)),
        u16::from_be(from.sin_port),
    ));
    Ok(Received {
        len: len as usize,
        from,
        arrived: timestamp(&header),
    })
}

fn timestamp(header: &libc::msghdr) -> Option<SystemTime> {
    // SAFETY: the CMSG_* walk stays within the control buffer the kernel filled, as declared by
    // `msg_controllen`; SCM_TIMESTAMPNS carries one timespec.
    unsafe {
        let mut message = libc::CMSG_FIRSTHDR(header);
        while !message.is_null() {
            if (*message).cmsg_level == libc::SOL_SOCKET
                && (*message).cmsg_type == libc::SCM_TIMESTAMPNS
            {
                let stamp: libc::timespec =
                    std::ptr::read_unaligned(libc::CMSG_DATA(message).cast());
                let since_epoch = Duration::new(
                    u64::try_from(stamp.tv_sec).ok()?,
                    u32::try_from(stamp.tv_nsec).ok()?,
                );
                return SystemTime::UNIX_EPOCH.checked_add(since_epoch);
            }
            message = libc::CMSG_NXTHDR(header, message);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::Clock;

    fn pair() -> (UdpSocket, UdpSocket) {
        let receiver = UdpSocket::bind("127.0.0.1:0").unwrap();
        let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
        (receiver, sender)
    }

    #[test]
    fn a_stamped_datagram_carries_the_time_it_was_queued_not_the_time_it_was_read() {
        let (receiver, sender) = pair();
        match enable(&receiver) {
            Ok(()) => {}
            // QEMU's user-mode emulation (the aarch64 tests) refuses the option; the SIL then
            // measures by read time, as without stamps.
            Err(e) if e.raw_os_error() == Some(libc::ENOPROTOOPT) => {
                eprintln!("SO_TIMESTAMPNS not available here ({e}): nothing to test");
                return;
            }
            Err(e) => panic!("SO_TIMESTAMPNS: {e}"),
        }
        // Linux turns stamping on through a deferred work item: until it has run, a datagram is
        // stamped when read. Let it run (a SIL flight enables stamps long before it measures).
        std::thread::sleep(Duration::from_millis(100));
        let clock = crate::time::MonotonicClock::new();
        let calendar = || SystemTime::UNIX_EPOCH + clock.unix_now();
        let before = calendar();
        sender
            .send_to(b"setpoint", receiver.local_addr().unwrap())
            .unwrap();
        let after_send = calendar();
        std::thread::sleep(Duration::from_millis(50));
        let mut buffer = [0u8; 64];
        let received = recv_stamped(&receiver, &mut buffer).unwrap();
        assert_eq!(&buffer[..received.len], b"setpoint");
        assert_eq!(received.from, sender.local_addr().unwrap());
        let arrived = received.arrived.expect("stamping is on");
        assert!(arrived >= before - Duration::from_millis(1), "{arrived:?}");
        // Read 50 ms later, stamped at the send.
        assert!(
            arrived <= after_send + Duration::from_millis(1),
            "{arrived:?} is later than the send ({after_send:?})"
        );
    }

    #[test]
    fn without_stamping_the_datagram_still_arrives_unstamped() {
        let (receiver, sender) = pair();
        sender
            .send_to(b"heartbeat", receiver.local_addr().unwrap())
            .unwrap();
        let mut buffer = [0u8; 64];
        let received = recv_stamped(&receiver, &mut buffer).unwrap();
        assert_eq!(&buffer[..received.len], b"heartbeat");
        assert!(received.arrived.is_none());
    }

    #[test]
    fn an_empty_nonblocking_socket_would_block() {
        let (receiver, _) = pair();
        receiver.set_nonblocking(true).unwrap();
        let mut buffer = [0u8; 64];
        let error = recv_stamped(&receiver, &mut buffer).err().unwrap();
        assert_eq!(error.kind(), io::ErrorKind::WouldBlock);
    }
}
