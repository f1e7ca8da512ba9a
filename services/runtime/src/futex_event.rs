//! The system's iceoryx2 service type, [`Ipc`]: `ipc::Service` with one part swapped, the
//! event's wake-up. iceoryx2's ipc event wakes a listener with a unix datagram: a `sendto`
//! per notification, and per wait a `fcntl`, a `setsockopt` for the timeout, the blocking
//! `recvfrom` and a non-blocking `fcntl` + `recvfrom` to empty the socket. Here the listener's
//! management segment (the shared memory iceoryx2 already creates for every listener, next to
//! the event bits) holds a futex word: a notification is an atomic swap and, only if the
//! listener sleeps, one `futex` wake; a wait is one `futex` wait. Everything else (event ids,
//! the notification state that spares repeated notifications, the storage and its cleanup
//! after a dead process) is iceoryx2's generic event (`iceoryx2_cal::event::common`), as for
//! its semaphore event, whose timed wait polls (a yielding, then sleeping loop) and so does
//! not fit a process that blocks with a timeout.
//!
//! Every process of a system must use the same service type; `runtime` opens everything with
//! this one.

#![allow(unsafe_code)]

use core::fmt::Debug;
use core::mem::MaybeUninit;
use core::ptr::NonNull;
use core::sync::atomic::{AtomicU32, Ordering};
use core::time::Duration;

use iceoryx2::service::internal::ServiceInternal;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_bb_lock_free::mpmc::counting_bit_set::RelocatableCountingBitSet;
use iceoryx2_bb_system_types::file_name::FileName;
use iceoryx2_bb_system_types::path::Path;
use iceoryx2_cal::dynamic_storage::DynamicStorage;
use iceoryx2_cal::event::common::EventImpl;
use iceoryx2_cal::event::trigger::{Configuration, HandlerInterface, State, WaiterInterface};
use iceoryx2_cal::event::{
    ListenerCreateError, ListenerWaitError, NotifierNotifyError, NotifierOpenError,
};
use iceoryx2_cal::named_concept::{NamedConceptPathHintRemoveError, NamedConceptRemoveError};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::{
    arc_sync_policy, bag, dynamic_storage, hash, monitoring, reactor, resizable_shared_memory,
    serialize, shared_memory, static_storage, zero_copy_connection,
};

/// Nothing pending, the listener awake.
const IDLE: u32 = 0;
/// A notification is pending.
const SIGNALED: u32 = 1;
/// The listener sleeps (or is about to) in `futex` wait on the word.
const SLEEPING: u32 = 2;

/// The futex word in a listener's management segment.
#[derive(Debug)]
#[repr(C)]
pub struct FutexMgmt {
    word: AtomicU32,
}

// SAFETY: a plain atomic word, no pointers: valid in any process that maps it.
unsafe impl ZeroCopySend for FutexMgmt {}

type FutexStorage = dynamic_storage::posix_shared_memory::Storage<
    State<RelocatableCountingBitSet, FutexMgmt>,
>;

/// The futex-woken event: iceoryx2's generic event over a futex trigger.
pub type FutexEvent =
    EventImpl<RelocatableCountingBitSet, FutexMgmt, FutexStorage, FutexNotify, FutexWait>;

fn futex_wake(word: &AtomicU32) {
    // SAFETY: `word` is a valid, aligned u32 in shared memory that stays mapped for the call;
    // FUTEX_WAKE only reads the address.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            1i32,
            core::ptr::null::<libc::timespec>(),
        );
    }
}

/// Sleeps while `word` is `SLEEPING`, at most `timeout` (`None`: no limit). Returns false on
/// a signal (EINTR); a wake-up, a changed word or the timeout return true.
fn futex_wait(word: &AtomicU32, timeout: Option<Duration>) -> bool {
    let ts = timeout.map(|t| libc::timespec {
        tv_sec: libc::time_t::try_from(t.as_secs()).unwrap_or(libc::time_t::MAX),
        tv_nsec: libc::c_long::from(t.subsec_nanos() as i32),
    });
    let ts_ptr = ts
        .as_ref()
        .map_or(core::ptr::null(), |t| core::ptr::from_ref(t));
    // SAFETY: `word` is a valid, aligned u32 in shared memory mapped for the whole call;
    // `ts_ptr` is null or points to a timespec that outlives the call. A shared (not private)
    // futex, since notifiers are other processes.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            SLEEPING,
            ts_ptr,
        )
    };
    !(r != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR))
}

/// The notifier's side: the listener's futex word.
#[derive(Debug)]
pub struct FutexNotify {
    word: NonNull<AtomicU32>,
}

// SAFETY: the word is an atomic in shared memory; the notifier that owns this handle also
// owns the storage mapping it (iceoryx2's `Handle` keeps both), so it outlives the pointer.
unsafe impl Send for FutexNotify {}
// SAFETY: see Send; all access is atomic.
unsafe impl Sync for FutexNotify {}

impl Abandonable for FutexNotify {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}

impl FutexNotify {
    fn word(&self) -> &AtomicU32 {
        // SAFETY: see `Send`: the mapping lives as long as the handle.
        unsafe { self.word.as_ref() }
    }
}

impl<S: DynamicStorage<State<RelocatableCountingBitSet, FutexMgmt>>>
    HandlerInterface<RelocatableCountingBitSet, FutexMgmt, S> for FutexNotify
{
    fn open(
        _name: &FileName,
        _config: &Configuration,
        mgmt: &FutexMgmt,
    ) -> Result<Self, NotifierOpenError> {
        Ok(Self {
            word: NonNull::from(&mgmt.word),
        })
    }

    fn notify(&self) -> Result<(), NotifierNotifyError> {
        if self.word().swap(SIGNALED, Ordering::SeqCst) == SLEEPING {
            futex_wake(self.word());
        }
        Ok(())
    }
}

/// The listener's side: waits on its own futex word.
#[derive(Debug)]
pub struct FutexWait {
    word: NonNull<AtomicU32>,
}

// SAFETY: as for `FutexNotify`: iceoryx2's `Waiter` owns the storage next to this.
unsafe impl Send for FutexWait {}
// SAFETY: see Send; all access is atomic.
unsafe impl Sync for FutexWait {}

impl Abandonable for FutexWait {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}

impl FutexWait {
    fn word(&self) -> &AtomicU32 {
        // SAFETY: the mapping lives as long as the waiter.
        unsafe { self.word.as_ref() }
    }

    /// Takes a pending notification, if any.
    fn take(&self) -> bool {
        self.word().swap(IDLE, Ordering::SeqCst) == SIGNALED
    }

    fn wait(&self, timeout: Option<Duration>) -> Result<(), ListenerWaitError> {
        if self.take() {
            return Ok(());
        }
        let deadline = timeout.map(|t| std::time::Instant::now() + t);
        loop {
            // announce the sleep; a notification in between turns the word to SIGNALED and
            // the futex wait returns at once
            if self
                .word()
                .compare_exchange(IDLE, SLEEPING, Ordering::SeqCst, Ordering::SeqCst)
                == Err(SIGNALED)
            {
                self.word().store(IDLE, Ordering::SeqCst);
                return Ok(());
            }
            let remaining = match deadline {
                Some(d) => {
                    let left = d.saturating_duration_since(std::time::Instant::now());
                    if left.is_zero() {
                        self.take();
                        return Ok(());
                    }
                    Some(left)
                }
                None => None,
            };
            let not_interrupted = futex_wait(self.word(), remaining);
            if self.take() {
                return Ok(());
            }
            if !not_interrupted {
                return Err(ListenerWaitError::InterruptSignal);
            }
        }
    }
}

impl<S: DynamicStorage<State<RelocatableCountingBitSet, FutexMgmt>>>
    WaiterInterface<RelocatableCountingBitSet, FutexMgmt, S> for FutexWait
{
    const IS_FILE_DESCRIPTOR_BASED: bool = false;

    unsafe fn remove(
        _name: &FileName,
        _config: &Configuration,
    ) -> Result<bool, NamedConceptRemoveError> {
        // nothing outside the management segment, which iceoryx2 removes
        Ok(true)
    }

    fn remove_path_hint(_value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
        Ok(())
    }

    fn create(
        _name: &FileName,
        _config: &Configuration,
        mgmt: &mut MaybeUninit<FutexMgmt>,
    ) -> Result<Self, ListenerCreateError> {
        let mgmt = mgmt.write(FutexMgmt {
            word: AtomicU32::new(IDLE),
        });
        Ok(Self {
            word: NonNull::from(&mgmt.word),
        })
    }

    fn try_wait(&self) -> Result<(), ListenerWaitError> {
        self.take();
        Ok(())
    }

    fn timed_wait(&self, timeout: Duration) -> Result<(), ListenerWaitError> {
        self.wait(Some(timeout))
    }

    fn blocking_wait(&self) -> Result<(), ListenerWaitError> {
        self.wait(None)
    }

    fn empty_buffer(&self) -> Result<(), ListenerWaitError> {
        self.take();
        Ok(())
    }
}

/// The system's iceoryx2 service type: `ipc::Service` with the futex event.
#[derive(Debug, Clone)]
pub struct Ipc {}

impl iceoryx2::service::Service for Ipc {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = FutexEvent;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
        arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl ServiceInternal<Ipc> for Ipc {}
