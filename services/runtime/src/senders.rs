//! Who sent a sample. iceoryx2 records, for every publisher of a service, the node that
//! created it, and a node's id carries the pid of the process that created the node: a
//! process's own registration, not a field of the payload that anyone can fill. A shell
//! receives through [`SubscriberWithSenders`] and hands the core a [`cores::Sender`] with
//! each message; the core decides whether that is the process it expects.
//!
//! A publisher is looked up once, when its first sample arrives; its pid is kept (publisher
//! ids are never reused), so a sample costs one comparison of ids after that.

use core::fmt::Debug;

use cores::Sender;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use shared_types::TopicOf;

use crate::{Runtime, RuntimeError};

/// The process whose node is `node` (the pid its id carries).
fn process_of(node: &iceoryx2::identifiers::UniqueNodeId) -> Sender {
    node.pid::<ipc::Service>()
        .ok()
        .and_then(|pid| u32::try_from(pid.value()).ok())
        .map_or(Sender::Unknown, Sender::Pid)
}

/// The processes that hold a publisher on `service` now (a publisher whose node is gone is
/// `Sender::Unknown`).
#[must_use]
pub fn publishers<T: Debug + Copy + ZeroCopySend + 'static>(
    service: &PortFactory<ipc::Service, T, ()>,
) -> Vec<Sender> {
    let mut found = Vec::new();
    service.dynamic_config().list_publishers(|p| {
        found.push(process_of(&p.node_id));
        CallbackProgression::Continue
    });
    found
}

/// A received sample and who published it.
pub type SampleFrom<T> = (Sample<ipc::Service, T, ()>, Sender);

/// Publishers whose pid is kept (more are looked up again, the oldest forgotten first).
const KEPT: usize = 32;

/// A subscriber of messages `T` that says who published each of them.
pub struct SubscriberWithSenders<T: Debug + Copy + ZeroCopySend + 'static> {
    service: PortFactory<ipc::Service, T, ()>,
    subscriber: Subscriber<ipc::Service, T, ()>,
    spec: shared_types::ServiceSpec,
    kept: [(u128, Sender); KEPT],
    len: usize,
    oldest: usize,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Debug for SubscriberWithSenders<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SubscriberWithSenders")
            .field("service", &self.spec.name)
            .field("publishers_known", &self.len)
            .finish_non_exhaustive()
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> SubscriberWithSenders<T> {
    pub(crate) fn open(
        rt: &Runtime,
        topic: TopicOf<T>,
        depth: crate::Depth,
    ) -> Result<Self, RuntimeError> {
        let spec = topic.spec();
        let service = rt.pub_sub::<T>(spec)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(depth.of(spec))
            .create()
            .map_err(|e| Runtime::err(spec, e))?;
        Ok(Self {
            service,
            subscriber,
            spec: *spec,
            kept: [(0, Sender::Unknown); KEPT],
            len: 0,
            oldest: 0,
        })
    }

    /// The next sample and who published it.
    ///
    /// # Errors
    /// The subscriber could not receive.
    pub fn receive(&mut self) -> Result<Option<SampleFrom<T>>, RuntimeError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| Runtime::err(&self.spec, e))?;
        Ok(sample.map(|s| {
            let sender = self.sender_of(s.header().publisher_id().value());
            (s, sender)
        }))
    }

    fn sender_of(&mut self, publisher: u128) -> Sender {
        if let Some((_, s)) = self.kept[..self.len]
            .iter()
            .find(|(id, _)| *id == publisher)
        {
            return *s;
        }
        let mut found = Sender::Unknown;
        self.service.dynamic_config().list_publishers(|p| {
            if p.publisher_id.value() != publisher {
                return CallbackProgression::Continue;
            }
            found = process_of(&p.node_id);
            CallbackProgression::Stop
        });
        // a publisher gone before it was looked up is not kept: it may be asked again
        if found != Sender::Unknown {
            if self.len < KEPT {
                self.kept[self.len] = (publisher, found);
                self.len += 1;
            } else {
                self.kept[self.oldest] = (publisher, found);
                self.oldest = (self.oldest + 1) % KEPT;
            }
        }
        found
    }
}

/// The server of a request-response service that says which process sent each request
/// (requests are rare: each is looked up, nothing kept).
pub struct ServerWithSenders<
    Q: Debug + Copy + ZeroCopySend + 'static,
    R: Debug + Copy + ZeroCopySend + 'static,
> {
    service:
        iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, Q, (), R, ()>,
    server: iceoryx2::port::server::Server<ipc::Service, Q, (), R, ()>,
    spec: shared_types::ServiceSpec,
}

impl<Q: Debug + Copy + ZeroCopySend + 'static, R: Debug + Copy + ZeroCopySend + 'static> Debug
    for ServerWithSenders<Q, R>
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ServerWithSenders")
            .field("service", &self.spec.name)
            .finish_non_exhaustive()
    }
}

/// A request to answer and who sent it.
pub type RequestFrom<Q, R> = (
    iceoryx2::active_request::ActiveRequest<ipc::Service, Q, (), R, ()>,
    Sender,
);

impl<Q: Debug + Copy + ZeroCopySend + 'static, R: Debug + Copy + ZeroCopySend + 'static>
    ServerWithSenders<Q, R>
{
    pub(crate) fn open(
        service: iceoryx2::service::port_factory::request_response::PortFactory<
            ipc::Service,
            Q,
            (),
            R,
            (),
        >,
        spec: &shared_types::ServiceSpec,
    ) -> Result<Self, RuntimeError> {
        let server = service
            .server_builder()
            .create()
            .map_err(|e| Runtime::err(spec, e))?;
        Ok(Self {
            service,
            server,
            spec: *spec,
        })
    }

    /// The next request and who sent it.
    ///
    /// # Errors
    /// The server could not receive.
    pub fn receive(&self) -> Result<Option<RequestFrom<Q, R>>, RuntimeError> {
        let request = self
            .server
            .receive()
            .map_err(|e| Runtime::err(&self.spec, e))?;
        Ok(request.map(|r| {
            let client = r.header().client_id().value();
            let mut sender = Sender::Unknown;
            self.service.dynamic_config().list_clients(|c| {
                if c.client_id.value() != client {
                    return CallbackProgression::Continue;
                }
                sender = process_of(&c.node_id);
                CallbackProgression::Stop
            });
            (r, sender)
        }))
    }
}

#[cfg(test)]
mod tests {
    use shared_types::{HEARTBEAT, Heartbeat};

    use super::*;

    #[test]
    fn a_sample_says_the_pid_of_the_process_that_published_it_not_what_it_says_itself() {
        let prefix = format!("senders{}", std::process::id());
        let rt = Runtime::new("senders-test", &prefix).unwrap();
        let mut beats = rt.subscriber_with_senders(HEARTBEAT).unwrap();
        let publisher = rt.publisher(HEARTBEAT).unwrap();
        // the payload claims another process
        publisher
            .send_copy(Heartbeat::new("controller", 1))
            .unwrap();
        publisher
            .send_copy(Heartbeat::new("controller", 2))
            .unwrap();
        let me = Sender::Pid(std::process::id());
        for claimed in [1, 2] {
            let (b, sender) = beats.receive().unwrap().expect("a sample");
            assert_eq!((b.pid, sender), (claimed, me));
        }
        assert!(beats.receive().unwrap().is_none());
        assert_eq!(beats.len, 1, "looked up once");
    }
}
