//! The operator's requests to the supervisor (start, stop, safe stop, resume, switch), on
//! their own port only: no number of watchers, dashboards or probes (which take the other
//! services' ports and limits) can keep a safe stop from going out.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::prelude::ipc;
use shared_types::{ControlRequest, ControlResponse};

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
}

/// A client of the supervisor's requests.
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

    /// Sends the supervisor a request and waits up to `timeout` for its answer, calling
    /// `meanwhile` every millisecond of the wait.
    ///
    /// # Errors
    /// No supervisor serves requests, or it did not answer in time.
    pub fn send(
        &self,
        request: ControlRequest,
        timeout: Duration,
        mut meanwhile: impl FnMut(),
    ) -> Result<ControlResponse, CommandError> {
        let pending = self
            .control
            .send_copy(request)
            .map_err(|e| CommandError::Send(format!("{e:?}")))?;
        if pending.number_of_server_connections() == 0 {
            return Err(CommandError::NoSupervisor {
                prefix: self.rt.prefix().to_owned(),
            });
        }
        let end = Instant::now() + timeout;
        loop {
            if let Ok(Some(r)) = pending.receive() {
                return Ok(*r.payload());
            }
            if Instant::now() >= end {
                return Err(CommandError::NoAnswer {
                    prefix: self.rt.prefix().to_owned(),
                    ms: timeout.as_millis(),
                });
            }
            meanwhile();
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}
