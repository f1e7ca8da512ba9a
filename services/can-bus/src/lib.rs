//! CAN FD transports behind one trait.
//!
//! - [`SocketCanBus`]: the kernel's CAN stack (`CanFdSocket`): a real CAN FD adapter, or vcan.
//! - [`EmulatedBus`]: a bus over iceoryx2 shared memory carrying the same frames, for machines
//!   without kernel CAN (the default). Every endpoint sees every frame but its own, in the order
//!   they were sent, as on a real bus.
//!
//! Both move raw [`can_codec::Frame`]s; what they mean is the codec's business.

use can_codec::Frame;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use runtime::{Runtime, RuntimeError};
use shared_types::CanFrame;

/// Why the bus could not be used.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("CAN interface `{interface}`: {error}")]
    Socket {
        interface: String,
        error: std::io::Error,
    },
    #[error("emulated bus: {0}")]
    Runtime(#[from] RuntimeError),
    #[error("emulated bus: {0}")]
    Emulated(String),
    /// A codec frame that cannot be a standard-id CAN FD frame (an id beyond 11 bits, a length
    /// CAN FD does not have).
    #[error("a frame that is not a standard-id CAN FD data frame")]
    Foreign,
}

/// A CAN FD bus endpoint.
pub trait CanTransport {
    /// Queues a frame for the bus.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;
    /// The next frame from the bus, if one is waiting (never blocks). Frames that are not
    /// standard-id CAN FD data frames are skipped and counted.
    fn receive(&mut self) -> Result<Option<Frame>, BusError>;
    /// What the transport counted of frames it could not deliver.
    fn stats(&self) -> TransportStats {
        TransportStats::default()
    }
}

/// The emulated bus: one iceoryx2 publish-subscribe service, every endpoint a publisher and a
/// subscriber on it.
pub struct EmulatedBus {
    publisher: Publisher<ipc::Service, CanFrame, ()>,
    subscriber: Subscriber<ipc::Service, CanFrame, ()>,
    endpoint: u32,
}

impl std::fmt::Debug for EmulatedBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatedBus")
            .field("endpoint", &self.endpoint)
            .finish_non_exhaustive()
    }
}

impl EmulatedBus {
    /// Joins the system's emulated bus as `endpoint` (a number unique on the bus).
    pub fn join(runtime: &Runtime, endpoint: u32) -> Result<Self, BusError> {
        Ok(Self {
            publisher: runtime.publisher(shared_types::CAN_BUS)?,
            subscriber: runtime.subscriber(shared_types::CAN_BUS)?,
            endpoint,
        })
    }
}

impl CanTransport for EmulatedBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let msg = CanFrame {
            sender: self.endpoint,
            id: frame.id,
            len: frame.len,
            data: frame.data,
        };
        self.publisher
            .send_copy(msg)
            .map_err(|e| BusError::Emulated(format!("{e:?}")))?;
        Ok(())
    }

    fn receive(&mut self) -> Result<Option<Frame>, BusError> {
        loop {
            match self
                .subscriber
                .receive()
                .map_err(|e| BusError::Emulated(format!("{e:?}")))?
            {
                None => return Ok(None),
                Some(s) if s.sender == self.endpoint => {}
                Some(s) => {
                    return Ok(Some(Frame {
                        id: s.id,
                        len: s.len,
                        data: s.data,
                    }));
                }
            }
        }
    }
}

/// The kernel's CAN FD socket on an interface (`can0`, `vcan0`).
///
/// The kernel drops frames without an error when a socket's receive queue is full, so the
/// socket is opened with a receive buffer sized for [`RECEIVE_BUFFER_FRAMES`] frames and with
/// `SO_RXQ_OVFL` on: every frame read carries the kernel's count of frames this socket lost,
/// which [`CanTransport::stats`] reports as `kernel_drops`.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: socketcan::CanFdSocket,
    interface: String,
    stats: TransportStats,
    cmsg: Vec<u8>,
}

/// Frames the receive queue of a [`SocketCanBus`] is sized for: 100 cycles of the largest
/// cycle (a SYNC, a COMMAND and every SENSORS frame), so a reader that stalls for 100 ms at
/// 1 kHz loses nothing.
pub const RECEIVE_BUFFER_FRAMES: usize = 100 * (2 + can_codec::MAX_SENSOR_FRAMES);

/// What the kernel charges a socket's receive queue per CAN FD frame, with margin: the socket
/// buffer's truesize (the 72-byte frame, the sk_buff and its CAN metadata, rounded to the
/// allocator's sizes) measured on vcan under Debian's 6.1 kernel is about 770 bytes.
const KERNEL_BYTES_PER_FRAME: usize = 1024;

/// The kernel's `struct canfd_frame` size (a classic `struct can_frame` is 16 bytes).
const CANFD_MTU: usize = 72;
/// Flags in a kernel frame's `can_id`: extended id, remote request, error frame.
const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// Counts a transport keeps about the frames it did not deliver.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TransportStats {
    /// Frames read from the bus that are not standard-id CAN FD data frames (classic CAN,
    /// extended ids, remote frames): skipped.
    pub foreign: u64,
    /// Frames the kernel dropped because this socket's receive queue was full.
    pub kernel_drops: u64,
    /// The receive buffer the kernel granted, in bytes (0 where there is none).
    pub receive_buffer_bytes: u64,
}

impl From<TransportStats> for cores::TransportCounts {
    fn from(t: TransportStats) -> Self {
        Self {
            foreign: t.foreign,
            kernel_drops: t.kernel_drops,
            receive_buffer_bytes: t.receive_buffer_bytes,
        }
    }
}

impl SocketCanBus {
    /// Opens `interface` in non-blocking CAN FD mode, with the receive queue sized for
    /// [`RECEIVE_BUFFER_FRAMES`] and the kernel's drop counter on. On a machine without kernel
    /// CAN this fails with the OS's reason (no such device, address family not supported).
    pub fn open(interface: &str) -> Result<Self, BusError> {
        Self::open_with_buffer(interface, RECEIVE_BUFFER_FRAMES)
    }

    /// As [`SocketCanBus::open`], with a receive queue for `frames` frames (the kernel
    /// enforces a minimum; without `CAP_NET_ADMIN` it caps the size at `net.core.rmem_max`).
    pub fn open_with_buffer(interface: &str, frames: usize) -> Result<Self, BusError> {
        use nix::sys::socket::{getsockopt, setsockopt, sockopt};
        use socketcan::Socket;
        let err = |source| BusError::Socket {
            interface: interface.to_owned(),
            error: source,
        };
        let errno = |e: nix::errno::Errno| err(std::io::Error::from(e));
        let socket = socketcan::CanFdSocket::open(interface).map_err(err)?;
        socket.set_nonblocking(true).map_err(err)?;
        // the kernel doubles what it is asked for (its bookkeeping overhead)
        let bytes = frames * KERNEL_BYTES_PER_FRAME / 2;
        if setsockopt(&socket, sockopt::RcvBufForce, &bytes).is_err() {
            setsockopt(&socket, sockopt::RcvBuf, &bytes).map_err(errno)?;
        }
        setsockopt(&socket, sockopt::RxqOvfl, &1).map_err(errno)?;
        let granted = getsockopt(&socket, sockopt::RcvBuf).map_err(errno)?;
        Ok(Self {
            socket,
            interface: interface.to_owned(),
            stats: TransportStats {
                receive_buffer_bytes: granted as u64,
                ..TransportStats::default()
            },
            cmsg: nix::cmsg_space!(u32),
        })
    }

    #[must_use]
    pub fn interface(&self) -> &str {
        &self.interface
    }

    /// Reads one kernel frame: its bytes and length, `None` when the queue is empty. Updates
    /// the drop count from the frame's ancillary data.
    fn read_raw(&mut self, buf: &mut [u8; CANFD_MTU]) -> Result<Option<usize>, BusError> {
        use nix::sys::socket::{ControlMessageOwned, MsgFlags, recvmsg};
        use std::os::fd::AsRawFd;
        let fd = self.socket.as_raw_fd();
        let mut iov = [std::io::IoSliceMut::new(buf)];
        let msg = match recvmsg::<()>(fd, &mut iov, Some(&mut self.cmsg), MsgFlags::MSG_DONTWAIT) {
            Ok(m) => m,
            Err(nix::errno::Errno::EAGAIN) => return Ok(None),
            Err(e) => {
                return Err(BusError::Socket {
                    interface: self.interface.clone(),
                    error: e.into(),
                });
            }
        };
        let n = msg.bytes;
        if let Ok(cmsgs) = msg.cmsgs() {
            for c in cmsgs {
                if let ControlMessageOwned::RxqOvfl(drops) = c {
                    self.stats.kernel_drops = u64::from(drops);
                }
            }
        }
        Ok(Some(n))
    }
}

/// The codec frame in a kernel frame's bytes (`struct canfd_frame`: `can_id` in native byte
/// order, `len`, `flags`, two reserved bytes, the payload), if it is a standard-id CAN FD data
/// frame.
#[must_use]
pub fn from_kernel_bytes(bytes: &[u8]) -> Option<Frame> {
    if bytes.len() != CANFD_MTU {
        return None;
    }
    let can_id = u32::from_ne_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
    if can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG) != 0 {
        return None;
    }
    let len = usize::from(bytes[4]);
    if !can_codec::FD_LENGTHS.contains(&len) {
        return None;
    }
    let mut data = [0u8; 64];
    data[..len].copy_from_slice(&bytes[8..8 + len]);
    Some(Frame {
        id: (can_id & 0x7ff) as u16,
        len: len as u8,
        data,
    })
}

/// The kernel frame for a codec frame (bit-rate switching on).
#[must_use]
pub fn to_kernel(frame: &Frame) -> Option<socketcan::CanFdFrame> {
    use socketcan::EmbeddedFrame;
    let id = socketcan::StandardId::new(frame.id)?;
    let mut k = socketcan::CanFdFrame::new(id, frame.payload())?;
    k.set_brs(true);
    Some(k)
}

/// The codec frame for a kernel frame, if it is a standard-id CAN FD data frame.
#[must_use]
pub fn from_kernel(frame: &socketcan::CanAnyFrame) -> Option<Frame> {
    use socketcan::EmbeddedFrame;
    let socketcan::CanAnyFrame::Fd(fd) = frame else {
        return None;
    };
    let socketcan::Id::Standard(id) = fd.id() else {
        return None;
    };
    let payload = fd.data();
    let mut data = [0u8; 64];
    data[..payload.len()].copy_from_slice(payload);
    Some(Frame {
        id: id.as_raw(),
        len: payload.len() as u8,
        data,
    })
}

impl CanTransport for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        use socketcan::Socket;
        let k = to_kernel(frame).ok_or(BusError::Foreign)?;
        self.socket
            .write_frame(&k)
            .map_err(|source| BusError::Socket {
                interface: self.interface.clone(),
                error: source,
            })
    }

    fn receive(&mut self) -> Result<Option<Frame>, BusError> {
        let mut buf = [0u8; CANFD_MTU];
        loop {
            let Some(n) = self.read_raw(&mut buf)? else {
                return Ok(None);
            };
            match from_kernel_bytes(&buf[..n]) {
                Some(f) => return Ok(Some(f)),
                None => self.stats.foreign += 1,
            }
        }
    }

    fn stats(&self) -> TransportStats {
        self.stats
    }
}

/// Which bus a process uses, as given on its command line: `emulated` (the default, iceoryx2)
/// or `socketcan:IFACE` (a kernel CAN FD interface such as `can0` or `vcan0`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusChoice {
    Emulated,
    SocketCan(String),
}

impl std::fmt::Display for BusChoice {
    /// As it is given on a command line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Emulated => f.write_str("emulated"),
            Self::SocketCan(iface) => write!(f, "socketcan:{iface}"),
        }
    }
}

impl std::str::FromStr for BusChoice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "emulated" {
            return Ok(Self::Emulated);
        }
        match s.strip_prefix("socketcan:") {
            Some(iface)
                if !iface.is_empty()
                    && iface.len() < 16
                    && iface
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.') =>
            {
                Ok(Self::SocketCan(iface.to_owned()))
            }
            Some(iface) => Err(format!(
                "`{iface}` is not a network interface name (1 to 15 letters, digits, `-`, `_`, `.`)"
            )),
            None => Err(format!(
                "unknown bus `{s}`: use `emulated` or `socketcan:IFACE` (e.g. socketcan:can0)"
            )),
        }
    }
}

/// The bus a process chose at start-up.
#[derive(Debug)]
pub enum AnyBus {
    Emulated(EmulatedBus),
    SocketCan(SocketCanBus),
}

impl AnyBus {
    /// Opens the chosen bus; `endpoint` numbers this process on the emulated bus.
    pub fn open(choice: &BusChoice, runtime: &Runtime, endpoint: u32) -> Result<Self, BusError> {
        Ok(match choice {
            BusChoice::Emulated => Self::Emulated(EmulatedBus::join(runtime, endpoint)?),
            BusChoice::SocketCan(iface) => Self::SocketCan(SocketCanBus::open(iface)?),
        })
    }
}

impl CanTransport for AnyBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        match self {
            Self::Emulated(b) => b.send(frame),
            Self::SocketCan(b) => b.send(frame),
        }
    }

    fn receive(&mut self) -> Result<Option<Frame>, BusError> {
        match self {
            Self::Emulated(b) => b.receive(),
            Self::SocketCan(b) => b.receive(),
        }
    }

    fn stats(&self) -> TransportStats {
        match self {
            Self::Emulated(b) => b.stats(),
            Self::SocketCan(b) => b.stats(),
        }
    }
}

/// The driver's view of a bus (`runtime::driver::drive_on_bus`).
impl runtime::driver::Frames for AnyBus {
    type Error = BusError;

    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        CanTransport::send(self, frame)
    }

    fn receive(&mut self) -> Result<Option<Frame>, BusError> {
        CanTransport::receive(self)
    }

    fn counts(&self) -> cores::TransportCounts {
        self.stats().into()
    }
}

#[cfg(test)]
mod tests;
