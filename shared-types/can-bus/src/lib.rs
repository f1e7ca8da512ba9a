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
    #[error("CAN interface `{interface}`: {source}")]
    Socket {
        interface: String,
        #[source]
        source: std::io::Error,
    },
    #[error("emulated bus: {0}")]
    Runtime(#[from] RuntimeError),
    #[error("emulated bus: {0}")]
    Emulated(String),
    /// A frame the kernel delivered that is not a CAN FD data frame with a standard id.
    #[error("ignored a frame that is not a standard-id CAN FD data frame")]
    Foreign,
}

/// A CAN FD bus endpoint.
pub trait CanTransport {
    /// Queues a frame for the bus.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;
    /// The next frame from the bus, if one is waiting (never blocks).
    fn receive(&mut self) -> Result<Option<Frame>, BusError>;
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
        let spec = shared_types::spec("can_bus")
            .ok_or_else(|| BusError::Emulated("no `can_bus` service spec".into()))?;
        Ok(Self {
            publisher: runtime.publisher(spec)?,
            subscriber: runtime.subscriber(spec)?,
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
#[derive(Debug)]
pub struct SocketCanBus {
    socket: socketcan::CanFdSocket,
    interface: String,
}

impl SocketCanBus {
    /// Opens `interface` in non-blocking CAN FD mode. On a machine without kernel CAN this
    /// fails with the OS's reason (no such device, address family not supported).
    pub fn open(interface: &str) -> Result<Self, BusError> {
        use socketcan::Socket;
        let err = |source| BusError::Socket {
            interface: interface.to_owned(),
            source,
        };
        let socket = socketcan::CanFdSocket::open(interface).map_err(err)?;
        socket.set_nonblocking(true).map_err(err)?;
        Ok(Self {
            socket,
            interface: interface.to_owned(),
        })
    }

    #[must_use]
    pub fn interface(&self) -> &str {
        &self.interface
    }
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
                source,
            })
    }

    fn receive(&mut self) -> Result<Option<Frame>, BusError> {
        use socketcan::Socket;
        match self.socket.read_frame() {
            Ok(f) => from_kernel(&f).map(Some).ok_or(BusError::Foreign),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(None),
            Err(source) => Err(BusError::Socket {
                interface: self.interface.clone(),
                source,
            }),
        }
    }
}

/// Which bus a process uses, as given on its command line: `emulated` (the default, iceoryx2)
/// or `socketcan:IFACE` (a kernel CAN FD interface such as `can0` or `vcan0`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusChoice {
    Emulated,
    SocketCan(String),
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
}

#[cfg(test)]
mod tests;
