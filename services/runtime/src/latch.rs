//! The wake-up of the 1 kHz path: two futex words in a small shared segment of the system.
//!
//! iceoryx2 carries every message; this only says "look now". An iceoryx2 event is a unix
//! datagram per listener: the gateway's notification of the eleven muscle nodes was eleven
//! `sendto`, each node's wake-up a `recvmsg` (and a `setsockopt` for its timeout), and each
//! node's answer one more `sendto` to the gateway (BENCHMARKS.md has the figures). Here:
//!
//! - `muscles`, a generation counter: whoever publishes what the muscle nodes wait for (the
//!   gateway's sensors, the controller's references) adds one and wakes every waiter with a
//!   single `futex(FUTEX_WAKE)`. A node waits while the counter is the one it has seen.
//!   In real time the nodes take the references that are in when their sensors come, so the
//!   controller rings only when a node has said it waits for references (`references_wanted`,
//!   lockstep): eleven wake-ups every fifth cycle for nothing would delay the next cycle.
//! - `commands`: the cycle whose commands the gateway collects (its low 16 bits, in the high
//!   half) and one bit per muscle node that has published its command of that cycle. Only the
//!   node that completes the set wakes the gateway; a node late for an older cycle finds
//!   another cycle there and leaves it alone.
//!
//! - `status`: a counter the supervisor adds one to after each status it publishes, so that a
//!   muscle node looks into the status service (an iceoryx2 receive, about a microsecond)
//!   only when there is something new there, not every cycle.
//!
//! A futex's timeout is a high-resolution timer, so the gateway's wait ends at its deadline
//! to the microsecond.
//!
//! The segment is `/dev/shm/anthrob_<prefix>_cycle_latch`. Under a supervisor, the supervisor
//! creates it, exclusively (`O_EXCL`) and with its mark, before it starts anything
//! ([`CycleLatch::create`]), and its processes only attach to it ([`CycleLatch::attach`]): one
//! missing, not the user's own, readable or writable by others, or without the mark (a page of
//! zeros) is refused. A latch removed or replaced while the system runs is seen by the
//! supervisor ([`CycleLatch::still_there`]): a process restarted then would get a page of its
//! own and never hear a safe stop, so the system faults. A process started by hand, without a
//! supervisor, creates it if it is not there ([`CycleLatch::open`]). The supervisor removes it
//! when the system has stopped and before a new start.

use core::ffi::c_void;
use core::ptr::NonNull;
use core::sync::atomic::{AtomicU32, Ordering};
use std::num::NonZeroUsize;
use std::time::Duration;

use nix::fcntl::OFlag;
use nix::sys::mman::{MapFlags, ProtFlags, mmap, munmap, shm_open, shm_unlink};
use nix::sys::stat::{Mode, fstat, stat};
use rustix::thread::futex;

/// Marks a segment laid out as [`Words`] (and its version).
const MAGIC: u32 = 0x414e_4c34; // "ANL4"
const SEGMENT_BYTES: usize = 4096;
use shared_types::MAX_MUSCLES;
// one bit per muscle node in the `commands` word's low half
const _: () = assert!(MAX_MUSCLES <= 16);

#[repr(C)]
struct Words {
    magic: AtomicU32,
    muscles: AtomicU32,
    commands: AtomicU32,
    references_wanted: AtomicU32,
    status: AtomicU32,
    /// The supervisor that created it (0: a system without one): where the operator's
    /// safe stop by signal goes (`crate::safe_stop`).
    supervisor: AtomicU32,
}

/// Why the latch could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum LatchError {
    #[error("invalid system prefix `{0}`")]
    Prefix(String),
    #[error("cycle latch `{name}`: {what}: {errno}")]
    Os {
        name: String,
        what: &'static str,
        errno: nix::errno::Errno,
    },
    #[error("cycle latch `{0}` holds something else (not a latch of this version)")]
    Foreign(String),
    #[error(
        "cycle latch `{0}` is missing: the supervisor creates it before it starts the system (is it running, with this prefix?)"
    )]
    Missing(String),
    #[error(
        "cycle latch `{name}` belongs to {}, not to {}: another user's system (or file) with this prefix, refused (choose another --prefix)",
        crate::user::describe(*uid),
        crate::user::describe(*own)
    )]
    Owner { name: String, uid: u32, own: u32 },
    #[error("cycle latch `{name}` has mode {mode:o}: others may read or write it: refused")]
    Exposed { name: String, mode: u32 },
    #[error("cycle latch `{0}` exists already: another system with this prefix is starting")]
    Exists(String),
}

/// How a process comes by the latch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Opening {
    /// The supervisor: a new one, exclusively, marked.
    Create,
    /// A supervised process: the supervisor's, marked, or nothing.
    Attach,
    /// A process without a supervisor: the existing one, or a new one.
    Open,
}

/// The system's cycle latch (see the module documentation).
pub struct CycleLatch {
    map: NonNull<c_void>,
    name: String,
    /// The segment's file (device, inode), to see it removed or replaced.
    file: (u64, u64),
}

impl core::fmt::Debug for CycleLatch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CycleLatch")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// The segment's name for `shm_open` (leading slash; the file is in /dev/shm).
fn segment_name(prefix: &str) -> Result<String, LatchError> {
    if crate::valid_prefix(prefix) {
        Ok(format!("/anthrob_{prefix}_cycle_latch"))
    } else {
        Err(LatchError::Prefix(prefix.to_owned()))
    }
}

/// The owner of the segment `name` and the user running, where it is another user's.
fn owner_of(name: &str) -> Option<(u32, u32)> {
    use std::os::unix::fs::MetadataExt as _;
    let uid = std::fs::symlink_metadata(format!("/dev/shm{name}"))
        .ok()?
        .uid();
    let own = crate::user::uid();
    (uid != own).then_some((uid, own))
}

/// The low 16 bits of a cycle, as the `commands` word's high half keeps them.
fn tag(cycle: u64) -> u32 {
    (cycle & 0xffff) as u32
}

fn timespec(d: Duration) -> futex::Timespec {
    futex::Timespec {
        tv_sec: i64::try_from(d.as_secs()).unwrap_or(i64::MAX),
        tv_nsec: i64::from(d.subsec_nanos()),
    }
}

impl CycleLatch {
    /// The supervisor's: creates the latch of the system `prefix`, exclusively (an existing
    /// one is an error: remove it first), marked as a latch of this version.
    ///
    /// # Errors
    /// An invalid prefix, a latch already there, or the system's refusal.
    pub fn create(prefix: &str) -> Result<Self, LatchError> {
        Self::with(prefix, Opening::Create)
    }

    /// A supervised process's: the latch the supervisor created. Refused when missing, not
    /// the user's own, open to others, or without the mark.
    ///
    /// # Errors
    /// As said, or the system's refusal.
    pub fn attach(prefix: &str) -> Result<Self, LatchError> {
        Self::with(prefix, Opening::Attach)
    }

    /// A process without a supervisor: the latch of the system `prefix`, created if it does
    /// not exist yet (checked as [`attach`](Self::attach) checks when it does).
    ///
    /// # Errors
    /// As [`attach`](Self::attach).
    pub fn open(prefix: &str) -> Result<Self, LatchError> {
        Self::with(prefix, Opening::Open)
    }

    /// [`attach`](Self::attach) when supervised, else [`open`](Self::open).
    ///
    /// # Errors
    /// As those.
    pub fn for_process(prefix: &str, supervised: bool) -> Result<Self, LatchError> {
        if supervised {
            Self::attach(prefix)
        } else {
            Self::open(prefix)
        }
    }

    fn with(prefix: &str, how: Opening) -> Result<Self, LatchError> {
        let name = segment_name(prefix)?;
        let os = |what: &'static str| {
            let name = name.clone();
            move |errno| LatchError::Os { name, what, errno }
        };
        let flags = match how {
            Opening::Create => OFlag::O_RDWR | OFlag::O_CREAT | OFlag::O_EXCL,
            Opening::Attach => OFlag::O_RDWR,
            Opening::Open => OFlag::O_RDWR | OFlag::O_CREAT,
        };
        let fd =
            shm_open(name.as_str(), flags, Mode::S_IRUSR | Mode::S_IWUSR).map_err(|errno| {
                match errno {
                    nix::errno::Errno::EEXIST => owner_of(&name).map_or_else(
                        || LatchError::Exists(name.clone()),
                        |(uid, own)| LatchError::Owner {
                            name: name.clone(),
                            uid,
                            own,
                        },
                    ),
                    nix::errno::Errno::ENOENT => LatchError::Missing(name.clone()),
                    errno => os("shm_open")(errno),
                }
            })?;
        let st = fstat(&fd).map_err(os("fstat"))?;
        let own = nix::unistd::geteuid().as_raw();
        if st.st_uid != own {
            return Err(LatchError::Owner {
                name,
                uid: st.st_uid,
                own,
            });
        }
        let mode = st.st_mode & 0o777;
        if mode & 0o077 != 0 {
            return Err(LatchError::Exposed { name, mode });
        }
        let want = i64::try_from(SEGMENT_BYTES).unwrap_or(i64::MAX);
        if st.st_size == 0 && how != Opening::Attach {
            // fresh: sized here (zero-filled); two first openers both set the same size
            nix::unistd::ftruncate(&fd, want).map_err(os("ftruncate"))?;
        } else if st.st_size < want {
            return Err(LatchError::Foreign(name));
        }
        let len = NonZeroUsize::new(SEGMENT_BYTES).ok_or(LatchError::Foreign(name.clone()))?;
        // SAFETY: a new shared mapping of a file this function opened and sized; it overlaps
        // nothing of this process, and it stays mapped until `drop` unmaps it
        #[allow(unsafe_code)]
        let map = unsafe {
            mmap(
                None,
                len,
                ProtFlags::PROT_READ | ProtFlags::PROT_WRITE,
                MapFlags::MAP_SHARED,
                &fd,
                0,
            )
        }
        .map_err(os("mmap"))?;
        let latch = Self {
            map,
            name,
            file: (st.st_dev, st.st_ino),
        };
        let magic = &latch.words().magic;
        match how {
            // the supervisor's is marked before anyone attaches; a page of zeros there is
            // none of its
            Opening::Attach => {
                if magic.load(Ordering::Acquire) != MAGIC {
                    return Err(LatchError::Foreign(latch.name.clone()));
                }
            }
            // a fresh segment is all zeros; anything else must carry the mark
            Opening::Create | Opening::Open => {
                if let Err(found) =
                    magic.compare_exchange(0, MAGIC, Ordering::AcqRel, Ordering::Acquire)
                    && found != MAGIC
                {
                    return Err(LatchError::Foreign(latch.name.clone()));
                }
            }
        }
        if how == Opening::Create {
            latch
                .words()
                .supervisor
                .store(std::process::id(), Ordering::Release);
        }
        Ok(latch)
    }

    /// The supervisor that created this latch (`None`: a system without one).
    #[must_use]
    pub fn supervisor_pid(&self) -> Option<u32> {
        Some(self.words().supervisor.load(Ordering::Acquire)).filter(|&p| p != 0)
    }

    /// Whether the segment this latch maps is still the system's (not removed, not replaced
    /// by another file of its name). A process restarted after a removal would attach to
    /// nothing, or to another page, and hear nothing of this one.
    #[must_use]
    pub fn still_there(&self) -> bool {
        let path = format!("/dev/shm{}", self.name);
        stat(path.as_str()).is_ok_and(|st| (st.st_dev, st.st_ino) == self.file)
    }

    /// Removes the latch of the system `prefix` (processes that have it open keep their
    /// mapping; the next open creates a new one). True if there was one.
    #[allow(clippy::must_use_candidate)] // most callers only tidy up
    pub fn remove(prefix: &str) -> bool {
        segment_name(prefix).is_ok_and(|n| shm_unlink(n.as_str()).is_ok())
    }

    fn words(&self) -> &Words {
        // SAFETY: the mapping is page aligned, SEGMENT_BYTES long and lives as long as `self`;
        // `Words` is six AtomicU32, for which every bit pattern is valid, and every access
        // to the shared memory (from any process) goes through these atomics
        #[allow(unsafe_code)]
        unsafe {
            self.map.cast::<Words>().as_ref()
        }
    }

    /// The muscle nodes' generation counter, for [`CycleLatch::wait_muscles`].
    #[must_use]
    pub fn muscles_generation(&self) -> u32 {
        self.words().muscles.load(Ordering::Acquire)
    }

    /// Wakes every muscle node: call after publishing what they wait for.
    pub fn ring_muscles(&self) {
        let w = &self.words().muscles;
        w.fetch_add(1, Ordering::AcqRel);
        // a failed wake only delays the nodes until their timeout
        // the kernel reads the count as an int: i32::MAX is "all" (u32::MAX would be -1, one)
        let _ = futex::wake(w, futex::Flags::empty(), i32::MAX.cast_unsigned());
    }

    /// Waits until the generation differs from `*seen` or `timeout` has passed, and records
    /// the generation found. Returns by how much it moved: how many publications at least
    /// are there to receive (0 after a timeout).
    pub fn wait_muscles(&self, seen: &mut u32, timeout: Duration) -> u32 {
        let w = &self.words().muscles;
        let now = w.load(Ordering::Acquire);
        if now == *seen {
            // returns at once if the counter moved in between (the kernel compares)
            let _ = futex::wait(w, futex::Flags::empty(), now, Some(&timespec(timeout)));
        }
        let after = w.load(Ordering::Acquire);
        let moved = after.wrapping_sub(*seen);
        *seen = after;
        moved
    }

    /// The supervisor, after publishing a status.
    pub fn status_published(&self) {
        self.words().status.fetch_add(1, Ordering::AcqRel);
    }

    /// How many statuses the supervisor has published (read it before receiving them: one
    /// published after the read is then received now or seen as new next time).
    #[must_use]
    pub fn status_generation(&self) -> u32 {
        self.words().status.load(Ordering::Acquire)
    }

    /// How many of the supervisor's statuses to receive now: all there are once it has
    /// published since `seen` (the generation, moved on to the newest), else none. A process
    /// looks for them only then: no receive on the 1 kHz path that finds nothing.
    pub fn statuses_to_take(&self, seen: &mut u32) -> u32 {
        let published = self.status_generation();
        if published == *seen {
            0
        } else {
            *seen = published;
            u32::MAX
        }
    }

    /// A muscle node waits for references (lockstep): the controller's next publication rings.
    /// Say it before looking for them a last time, so that a publication in between is seen
    /// either by that look or by the ring.
    pub fn want_references(&self) {
        self.words().references_wanted.store(1, Ordering::Release);
    }

    /// The controller, after publishing references: wakes the muscle nodes if one waits for
    /// them. True if it rang.
    #[allow(clippy::must_use_candidate)] // the controller only rings
    pub fn ring_muscles_if_wanted(&self) -> bool {
        let wanted = self.words().references_wanted.swap(0, Ordering::AcqRel) != 0;
        if wanted {
            self.ring_muscles();
        }
        wanted
    }

    /// The gateway, before publishing the sensors of `cycle`: collect that cycle's commands.
    pub fn open_commands(&self, cycle: u64) {
        self.words()
            .commands
            .store(tag(cycle) << 16, Ordering::Release);
    }

    /// Muscle node `muscle` (of `count`) has published its command of `cycle`. The node that
    /// completes the set wakes the gateway; a command of another cycle than the one collected
    /// changes nothing.
    pub fn command_in(&self, cycle: u64, muscle: usize, count: usize) {
        if muscle >= MAX_MUSCLES.min(count) {
            return;
        }
        let w = &self.words().commands;
        let bit = 1u32 << muscle;
        let mut cur = w.load(Ordering::Acquire);
        loop {
            if cur >> 16 != tag(cycle) || cur & bit != 0 {
                return;
            }
            match w.compare_exchange_weak(cur, cur | bit, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => break,
                Err(now) => cur = now,
            }
        }
        if complete(cur | bit, cycle, count) {
            let _ = futex::wake(w, futex::Flags::empty(), 1);
        }
    }

    /// Whether all `count` commands of `cycle` are in.
    #[must_use]
    pub fn commands_in(&self, cycle: u64, count: usize) -> bool {
        complete(self.words().commands.load(Ordering::Acquire), cycle, count)
    }

    /// Which of `cycle`'s commands are in: bit `i` for muscle `i` (none while another cycle
    /// is collected).
    #[must_use]
    pub fn commands_of(&self, cycle: u64) -> u32 {
        let word = self.words().commands.load(Ordering::Acquire);
        if word >> 16 == tag(cycle) {
            word & full(MAX_MUSCLES)
        } else {
            0
        }
    }

    /// The gateway: waits until all `count` commands of `cycle` are in or `timeout` has
    /// passed (on a high-resolution timer). True if they are in.
    #[must_use]
    pub fn wait_commands(&self, cycle: u64, count: usize, timeout: Duration) -> bool {
        let w = &self.words().commands;
        let cur = w.load(Ordering::Acquire);
        if complete(cur, cycle, count) {
            return true;
        }
        let _ = futex::wait(w, futex::Flags::empty(), cur, Some(&timespec(timeout)));
        self.commands_in(cycle, count)
    }

    /// The gateway: [`CycleLatch::wait_commands`] again after every early wake-up (a bit
    /// set, a spurious wake-up) until all `count` commands of `cycle` are in (true) or the
    /// monotonic clock ([`crate::monotonic_ns`]) reaches `deadline_ns` (false).
    #[must_use]
    pub fn wait_commands_until(&self, cycle: u64, count: usize, deadline_ns: u64) -> bool {
        loop {
            let now = crate::monotonic_ns();
            if now >= deadline_ns {
                return false;
            }
            if self.wait_commands(cycle, count, Duration::from_nanos(deadline_ns - now)) {
                return true;
            }
        }
    }
}

/// Whether the `commands` word `word` holds all `count` commands of `cycle`.
fn complete(word: u32, cycle: u64, count: usize) -> bool {
    word >> 16 == tag(cycle) && word & full(count) == full(count)
}

/// The bits of `count` muscle nodes.
fn full(count: usize) -> u32 {
    let n = count.min(MAX_MUSCLES);
    if n == 0 { 0 } else { (1u32 << n) - 1 }
}

impl Drop for CycleLatch {
    fn drop(&mut self) {
        // SAFETY: the mapping `open` made, unmapped once; no reference from `words` outlives
        // `self`
        #[allow(unsafe_code)]
        let _ = unsafe { munmap(self.map, SEGMENT_BYTES) };
    }
}
