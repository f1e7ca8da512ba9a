//! The operator's requests to the supervisor (start, stop, safe stop, resume, switch), on
//! their own port only: no number of watchers, dashboards or probes (which take the other
//! services' ports and limits) can keep a safe stop from going out.

use std::time::{Duration, Instant};

use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::prelude::ipc;
use shared_types::{ControlRequest, ControlResponse, LinkState, RemoteRequest};

use crate::{Runtime, RuntimeError};

/// Why a request got no answer.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("sending the request: {0}")]
    Send(String),
    #[error(
        "no supervisor serves commands on system `{prefix}` (is it running, with this --prefix?)"
    )]
    NoSupervisor { prefix: String },
    #[error("the supervisor of system `{prefix}` did not answer within {ms} ms")]
    NoAnswer { prefix: String, ms: u128 },
    #[error(
        "the link to the robot is {state} (the robot's tunnel last heard {heard}): the request \
         cannot reach it; a safe stop on the robot's host does not depend on the link"
    )]
    LinkDown { state: String, heard: String },
    #[error("the robot's tunnel did not answer within {ms} ms")]
    NoAnswerOverLink { ms: u128 },
}

type ControlPending = PendingResponse<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// A request on its way to the supervisor ([`Commander::begin`]).
pub struct Pending {
    response: ControlPending,
    until: Instant,
    prefix: String,
    timeout: Duration,
}

impl std::fmt::Debug for Pending {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pending")
            .field("prefix", &self.prefix)
            .finish_non_exhaustive()
    }
}

impl Pending {
    /// The answer once it is in, or why there is none once the time is up; `None` meanwhile.
    #[must_use]
    pub fn poll(&self) -> Option<Result<ControlResponse, CommandError>> {
        if let Ok(Some(r)) = self.response.receive() {
            return Some(Ok(*r.payload()));
        }
        (Instant::now() >= self.until).then(|| {
            Err(CommandError::NoAnswer {
                prefix: self.prefix.clone(),
                ms: self.timeout.as_millis(),
            })
        })
    }
}

/// A client of the supervisor's requests: by its request port on its own host, or, on a
/// host whose tunnel links it to the robot (`services/tunnel`), through the tunnel.
pub struct Commander {
    rt: Runtime,
    control: Client<ipc::Service, ControlRequest, (), ControlResponse, ()>,
}

impl std::fmt::Debug for Commander {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Commander")
            .field("prefix", &self.rt.prefix())
            .finish_non_exhaustive()
    }
}

/// How often a request through the tunnel is sent again until its answer comes (the
/// robot's tunnel answers a repeated one once).
const RESEND_EVERY: Duration = Duration::from_millis(200);

impl Commander {
    /// The request port of system `prefix`, as node `name`.
    ///
    /// # Errors
    /// No node or port to be had.
    pub fn new(prefix: &str, name: &str) -> Result<Self, CommandError> {
        let rt = Runtime::new(name, prefix)?;
        Ok(Self {
            control: rt.client(shared_types::SUPERVISOR_CONTROL)?,
            rt,
        })
    }

    /// Sends the supervisor of this host a request; its answer is to be polled.
    ///
    /// # Errors
    /// No supervisor serves requests here.
    pub fn begin(
        &self,
        request: ControlRequest,
        timeout: Duration,
    ) -> Result<Pending, CommandError> {
        let pending = self
            .control
            .send_copy(request)
            .map_err(|e| CommandError::Send(format!("{e:?}")))?;
        if pending.number_of_server_connections() == 0 {
            return Err(CommandError::NoSupervisor {
                prefix: self.rt.prefix().to_owned(),
            });
        }
        Ok(Pending {
            response: pending,
            until: Instant::now() + timeout,
            prefix: self.rt.prefix().to_owned(),
            timeout,
        })
    }

    /// Sends the supervisor a request and waits up to `timeout` for its answer, calling
    /// `meanwhile` every millisecond of the wait. With no supervisor on this host but a
    /// tunnel to the robot's, the request goes through the tunnel.
    ///
    /// # Errors
    /// No supervisor serves requests, or it did not answer in time.
    pub fn send(
        &self,
        request: ControlRequest,
        timeout: Duration,
        mut meanwhile: impl FnMut(),
    ) -> Result<ControlResponse, CommandError> {
        let pending = match self.begin(request, timeout) {
            Ok(p) => p,
            Err(CommandError::NoSupervisor { prefix }) => {
                return self
                    .through_tunnel(request, timeout, &mut meanwhile)?
                    .ok_or(CommandError::NoSupervisor { prefix });
            }
            Err(e) => return Err(e),
        };
        loop {
            if let Some(answer) = pending.poll() {
                return answer;
            }
            meanwhile();
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// The request through this host's tunnel to the robot; `None` if no tunnel runs here.
    fn through_tunnel(
        &self,
        request: ControlRequest,
        timeout: Duration,
        meanwhile: &mut impl FnMut(),
    ) -> Result<Option<ControlResponse>, CommandError> {
        let statuses = self.rt.subscriber(shared_types::LINK_STATUS)?;
        // the tunnel says its link's state every 100 ms
        let Some(link) = wait_for(timeout.min(Duration::from_millis(300)), meanwhile, || {
            statuses.receive().ok().flatten().map(|s| *s.payload())
        }) else {
            return Ok(None);
        };
        if link.state() != Ok(LinkState::Up) {
            return Err(CommandError::LinkDown {
                state: link.state().map_or("unknown", LinkState::name).to_owned(),
                heard: if link.last_heard_ms == u32::MAX {
                    "never".to_owned()
                } else {
                    format!("{} ms ago", link.last_heard_ms)
                },
            });
        }
        let responses = self.rt.subscriber(shared_types::REMOTE_RESPONSES)?;
        let requests = self.rt.publisher(shared_types::REMOTE_REQUESTS)?;
        let remote = RemoteRequest {
            id: crate::unix_ns(),
            host: link.host,
            command: request.command,
            controller: request.controller,
        };
        let end = Instant::now() + timeout;
        let mut next_send = Instant::now();
        loop {
            if Instant::now() >= next_send {
                requests
                    .send_copy(remote)
                    .map_err(|e| CommandError::Send(format!("{e:?}")))?;
                next_send += RESEND_EVERY;
            }
            while let Ok(Some(r)) = responses.receive() {
                if r.id == remote.id && r.host == remote.host {
                    return Ok(Some(r.control_response()));
                }
            }
            if Instant::now() >= end {
                return Err(CommandError::NoAnswerOverLink {
                    ms: timeout.as_millis(),
                });
            }
            meanwhile();
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// The first value `f` gives within `timeout` (tried every millisecond).
fn wait_for<T>(
    timeout: Duration,
    meanwhile: &mut impl FnMut(),
    mut f: impl FnMut() -> Option<T>,
) -> Option<T> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end {
            return None;
        }
        meanwhile();
        std::thread::sleep(Duration::from_millis(1));
    }
}
