//! The CAN FD wire format between the CAN gateway and the motor drivers.
//!
//! A pure codec: frames in, frames out, no sockets. Per 1 kHz cycle:
//!
//! | frame | id | direction | payload (little endian) | length |
//! |---|---|---|---|---|
//! | SYNC | 0x080 | gateway -> drivers | cycle u32, alive u8, flags u8, MAC, CRC-16 | 16 |
//! | COMMAND | 0x100 | gateway -> drivers | cycle u32, alive u8, count u8, count x voltage i16 (mV; i16::MIN = none), MAC, CRC-16 | 16 + 2 count, rounded up to a CAN FD length |
//! | SENSORS k | 0x200 + k | drivers -> gateway | cycle u32, alive u8, count/elbow u8, count x (position i24 counts, velocity i16 (2 mrad/s), force i16 (10 mN), status u8), [elbow i32 (urad)], MAC, CRC-16 | up to 64 |
//!
//! Sensor frame k carries muscles 6k .. 6k + 5; the last one also carries the elbow
//! potentiometer. The MAC, in the manner of AUTOSAR SecOC, is HMAC-SHA256 under the bus's key
//! ([`BusKey`]) over the frame id and every payload byte before it, truncated to its first
//! [`MAC_BYTES`] bytes; the frame's cycle and alive counter are its freshness value. The CRC
//! (CRC-16/CCITT-FALSE, as in AUTOSAR E2E profile 5) covers the frame id and every payload
//! byte before it, the MAC included, so a frame that arrives under the wrong id fails it too,
//! and a corrupted frame is told from a forged one. Every sender keeps one alive counter per
//! frame id.
//!
//! [`Receiver`] checks every frame before anything reads it, as AUTOSAR E2E profile 5 does:
//! length, CRC, the MAC (a frame made without the bus's key is rejected before its content
//! counts for anything: no run of them makes a new base), an id this receiver takes, the cycle (a data frame for another cycle than the
//! one expected is stale; a SYNC neither goes back nor jumps beyond [`SYNC_WINDOW`]), the
//! alive counter (the last one again is a replay, a step beyond [`MAX_COUNTER_DELTA`] out of
//! sequence), one data frame per id and cycle. Rejected frames are counted by reason and
//! never applied; a run of [`RESYNC_AFTER`] consistent rejections (a sender that started
//! anew) makes it take a new base. [`bus_load`] computes the bus time of one cycle from this
//! layout.

use crc::{CRC_16_IBM_3740, CRC_64_XZ, Crc, Table};
use hmac::{Hmac, Mac as _};
use sha2::Sha256;

/// Most muscles a cycle's frames carry (`shared_types::MAX_MUSCLES`).
pub use shared_types::MAX_MUSCLES;
pub const SYNC_ID: u16 = 0x080;
pub const COMMAND_ID: u16 = 0x100;
pub const SENSOR_ID_BASE: u16 = 0x200;
pub const MUSCLES_PER_SENSOR_FRAME: usize = 6;
/// Sensor frames at most: the muscles' plus one for the elbow when the last is full.
pub const MAX_SENSOR_FRAMES: usize = MAX_MUSCLES.div_ceil(MUSCLES_PER_SENSOR_FRAME) + 1;
/// Voltage value meaning "no command for this muscle this cycle".
pub const NO_COMMAND: i16 = i16::MIN;
/// A sensor sample's status bit: the force sensor's reading is not valid (the board could
/// not read it, or it read NaN).
pub const STATUS_FORCE_INVALID: u8 = 0x01;

/// Units on the wire.
pub const VELOCITY_LSB_RAD_S: f64 = 2e-3;
pub const FORCE_LSB_N: f64 = 1e-2;
pub const VOLTAGE_LSB_V: f64 = 1e-3;
pub const ELBOW_LSB_RAD: f64 = 1e-6;

// slice-by-16 tables: the same CRC, a third of the work per byte of a 64-byte frame
const CRC16: Crc<u16, Table<16>> = Crc::<u16, Table<16>>::new(&CRC_16_IBM_3740);
const CRC64: Crc<u64, Table<16>> = Crc::<u64, Table<16>>::new(&CRC_64_XZ);
const HEADER: usize = 6;
const MUSCLE_BYTES: usize = 8;
/// Bytes of a frame's truncated MAC (64 bits: a forger's guess holds once in 2^64).
pub const MAC_BYTES: usize = 8;
/// What every frame carries besides its header and data: the MAC and the CRC.
const TRAILER: usize = MAC_BYTES + 2;

/// The bus's key: what authenticates every frame (SecOC's MAC key), made per run by the
/// supervisor and handed to the gateway and the drivers. The MAC's keyed state is computed
/// once; a frame's MAC copies it (no allocation).
#[derive(Clone)]
pub struct BusKey {
    keyed: Hmac<Sha256>,
}

impl core::fmt::Debug for BusKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("BusKey(..)")
    }
}

impl Default for BusKey {
    fn default() -> Self {
        Self::public()
    }
}

/// Bytes of a bus key.
pub const BUS_KEY_BYTES: usize = 32;

/// A bus key's bytes, as configurations carry them (copied; said as nothing in logs).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct BusSecret(pub [u8; BUS_KEY_BYTES]);

impl core::fmt::Debug for BusSecret {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(if *self == Self::PUBLIC {
            "BusSecret(public)"
        } else {
            "BusSecret(..)"
        })
    }
}

impl Default for BusSecret {
    fn default() -> Self {
        Self::PUBLIC
    }
}

/// Why a bus key's text is not one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BusKeyError {
    #[error("a bus key is 64 hexadecimal digits, not {0} characters")]
    Length(usize),
    #[error("a bus key is hexadecimal digits: character {0} is not one")]
    NotHex(usize),
}

impl BusSecret {
    /// The key everyone knows ([`BusKey::public`]).
    pub const PUBLIC: Self = Self([0; BUS_KEY_BYTES]);

    /// The key of these bytes.
    #[must_use]
    pub fn key(&self) -> BusKey {
        BusKey::from_bytes(&self.0)
    }

    /// From its text: 64 hexadecimal digits (surrounding white space ignored).
    ///
    /// # Errors
    /// Not 64 hexadecimal digits.
    pub fn from_hex(text: &str) -> Result<Self, BusKeyError> {
        let t = text.trim();
        if t.len() != 2 * BUS_KEY_BYTES {
            return Err(BusKeyError::Length(t.chars().count()));
        }
        let mut out = [0; BUS_KEY_BYTES];
        for (i, c) in t.bytes().enumerate() {
            let v = (c as char).to_digit(16).ok_or(BusKeyError::NotHex(i + 1))? as u8;
            out[i / 2] |= if i % 2 == 0 { v << 4 } else { v };
        }
        Ok(Self(out))
    }

    /// Its text: 64 hexadecimal digits.
    #[must_use]
    pub fn to_hex(&self) -> String {
        use core::fmt::Write as _;
        self.0.iter().fold(String::new(), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
    }
}

impl BusKey {
    #[must_use]
    pub fn from_bytes(bytes: &[u8; BUS_KEY_BYTES]) -> Self {
        Self {
            keyed: <Hmac<Sha256> as hmac::Mac>::new_from_slice(bytes)
                .expect("HMAC takes a key of any length"),
        }
    }

    /// The key everyone knows (all zeros): what a bus without a run's key uses (a process run
    /// by hand, the in-process experiment, the simulation). It authenticates nothing.
    #[must_use]
    pub fn public() -> Self {
        Self::from_bytes(&[0; BUS_KEY_BYTES])
    }

    /// The truncated MAC of a frame's id and the bytes before its MAC.
    fn mac(&self, id: u16, bytes: &[u8]) -> [u8; MAC_BYTES] {
        let mut m = self.keyed.clone();
        m.update(&id.to_le_bytes());
        m.update(bytes);
        let full = m.finalize().into_bytes();
        let mut out = [0; MAC_BYTES];
        out.copy_from_slice(&full[..MAC_BYTES]);
        out
    }
}

/// The payload sizes CAN FD allows.
pub const FD_LENGTHS: [usize; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// The smallest CAN FD length that holds `n` bytes.
#[must_use]
pub fn fd_length(n: usize) -> Option<usize> {
    FD_LENGTHS.iter().copied().find(|&l| l >= n)
}

/// A raw CAN FD frame (standard 11-bit id).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    pub id: u16,
    pub len: u8,
    pub data: [u8; 64],
}

impl Frame {
    #[must_use]
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(64)]
    }

    /// The frame's cycle and alive counter, if it is long enough to carry them.
    #[must_use]
    pub fn header(&self) -> Option<(u32, u8)> {
        (usize::from(self.len) >= HEADER + TRAILER && usize::from(self.len) <= 64).then(|| {
            let d = &self.data;
            (u32::from_le_bytes([d[0], d[1], d[2], d[3]]), d[4])
        })
    }

    /// What names the frame among a run's frames (a journal's key, a recording's index): a
    /// 64-bit CRC of its id, length and payload. Two frames of one key are the same frame
    /// (but for one pair in 2^64).
    #[must_use]
    pub fn key(&self) -> u64 {
        let mut d = CRC64.digest();
        d.update(&self.id.to_le_bytes());
        d.update(&[self.len]);
        d.update(self.payload());
        d.finalize()
    }

    /// A copy with another cycle and alive counter, sealed with a valid CRC but without the
    /// bus's key (its MAC is the original's): what a faulty or hostile sender on the bus could
    /// put on it (for fault injection; `None` for a frame too short to carry a header).
    #[must_use]
    pub fn forged(&self, cycle: u32, alive: u8) -> Option<Self> {
        self.header()?;
        let mut f = *self;
        f.data[0..4].copy_from_slice(&cycle.to_le_bytes());
        f.data[4] = alive;
        f.seal_crc();
        Some(f)
    }

    /// A copy with another cycle and alive counter sealed as a sender with the bus's key
    /// seals it (a sender that started anew, or a faulty one: what its MAC cannot tell).
    #[must_use]
    pub fn resealed(&self, key: &BusKey, cycle: u32, alive: u8) -> Option<Self> {
        let mut f = self.forged(cycle, alive)?;
        f.seal(key);
        Some(f)
    }

    /// Whether its CRC matches its id and payload (a corrupted frame's does not, but for one
    /// in 65536 random corruptions).
    #[must_use]
    pub fn crc_matches(&self) -> bool {
        let n = usize::from(self.len);
        if !(HEADER + TRAILER..=64).contains(&n) {
            return false;
        }
        let crc = u16::from_le_bytes([self.data[n - 2], self.data[n - 1]]);
        crc == crc_of(self.id, &self.data[..n - 2])
    }

    /// Whether its MAC is the one `key` gives its id and payload.
    #[must_use]
    pub fn mac_matches(&self, key: &BusKey) -> bool {
        let n = usize::from(self.len);
        if !(HEADER + TRAILER..=64).contains(&n) {
            return false;
        }
        let m = n - TRAILER;
        // the comparison's time does not depend on where the bytes differ
        key.mac(self.id, &self.data[..m])
            .iter()
            .zip(&self.data[m..m + MAC_BYTES])
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
    }

    fn new(id: u16, len: usize) -> Self {
        Self {
            id,
            len: len as u8,
            data: [0; 64],
        }
    }

    /// Its MAC under `key`, then its CRC.
    fn seal(&mut self, key: &BusKey) {
        let n = usize::from(self.len);
        let m = n - TRAILER;
        let mac = key.mac(self.id, &self.data[..m]);
        self.data[m..m + MAC_BYTES].copy_from_slice(&mac);
        self.seal_crc();
    }

    fn seal_crc(&mut self) {
        let n = usize::from(self.len);
        let crc = crc_of(self.id, &self.data[..n - 2]);
        self.data[n - 2..n].copy_from_slice(&crc.to_le_bytes());
    }
}

fn crc_of(id: u16, bytes: &[u8]) -> u16 {
    let mut d = CRC16.digest();
    d.update(&id.to_le_bytes());
    d.update(bytes);
    d.finalize()
}

/// One muscle's reading as its driver sends it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MuscleSample {
    /// Encoder position, counts (24 bits on the wire).
    pub position_counts: i32,
    /// Spindle velocity in units of [`VELOCITY_LSB_RAD_S`].
    pub velocity: i16,
    /// Force in units of [`FORCE_LSB_N`].
    pub force: i16,
    /// Driver status bits (bit 0: watchdog cut the voltage; bit 1: a command was applied).
    pub status: u8,
}

/// The decoded messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    Sync {
        cycle: u32,
    },
    Command {
        cycle: u32,
        count: u8,
        voltage: [i16; MAX_MUSCLES],
    },
    Sensors {
        cycle: u32,
        frame: u8,
        count: u8,
        muscles: [MuscleSample; MUSCLES_PER_SENSOR_FRAME],
        elbow: Option<i32>,
    },
}

/// Per-sender state: the alive counters of the frames it sends, and the bus's key it seals
/// them with.
#[derive(Debug, Clone, Default)]
pub struct Sender {
    alive: [u8; SLOTS],
    key: BusKey,
}

fn slot(id: u16) -> Option<usize> {
    match id {
        SYNC_ID => Some(0),
        COMMAND_ID => Some(1),
        i if (SENSOR_ID_BASE..SENSOR_ID_BASE + MAX_SENSOR_FRAMES as u16).contains(&i) => {
            Some(2 + usize::from(i - SENSOR_ID_BASE))
        }
        _ => None,
    }
}

/// Why a message cannot be encoded (a caller error: too many muscles).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("{0} muscles in one frame, at most {1}")]
    TooMany(usize, usize),
}

impl Sender {
    /// A sender under the public key ([`BusKey::public`]).
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// A sender that seals its frames under `key`.
    #[must_use]
    pub fn keyed(key: BusKey) -> Self {
        Self {
            alive: [0; SLOTS],
            key,
        }
    }

    fn next_alive(&mut self, id: u16) -> u8 {
        let s = slot(id).expect("known id");
        let a = self.alive[s];
        self.alive[s] = a.wrapping_add(1);
        a
    }

    fn header(&mut self, frame: &mut Frame, cycle: u32, byte5: u8) {
        frame.data[0..4].copy_from_slice(&cycle.to_le_bytes());
        frame.data[4] = self.next_alive(frame.id);
        frame.data[5] = byte5;
    }

    #[must_use]
    pub fn sync(&mut self, cycle: u32) -> Frame {
        let mut f = Frame::new(SYNC_ID, HEADER + TRAILER);
        self.header(&mut f, cycle, 0);
        f.seal(&self.key);
        f
    }

    /// A command frame for the first `voltage.len()` muscles; `None` entries are sent as
    /// [`NO_COMMAND`]. Volts are rounded to millivolts and saturated to the i16 range.
    pub fn command(&mut self, cycle: u32, voltage_v: &[Option<f64>]) -> Result<Frame, EncodeError> {
        let m = voltage_v.len();
        if m > MAX_MUSCLES {
            return Err(EncodeError::TooMany(m, MAX_MUSCLES));
        }
        let len = fd_length(HEADER + 2 * m + TRAILER).expect("fits in 64");
        let mut f = Frame::new(COMMAND_ID, len);
        self.header(&mut f, cycle, m as u8);
        for (i, v) in voltage_v.iter().enumerate() {
            let raw = match v {
                Some(v) if v.is_finite() => (v / VOLTAGE_LSB_V)
                    .round()
                    .clamp(f64::from(i16::MIN + 1), f64::from(i16::MAX))
                    as i16,
                _ => NO_COMMAND,
            };
            f.data[HEADER + 2 * i..HEADER + 2 * i + 2].copy_from_slice(&raw.to_le_bytes());
        }
        f.seal(&self.key);
        Ok(f)
    }

    /// Sensor frame `frame` with up to six muscles and, on the last frame, the elbow.
    pub fn sensors(
        &mut self,
        cycle: u32,
        frame: u8,
        muscles: &[MuscleSample],
        elbow: Option<i32>,
    ) -> Result<Frame, EncodeError> {
        let n = muscles.len();
        if n > MUSCLES_PER_SENSOR_FRAME || usize::from(frame) >= MAX_SENSOR_FRAMES {
            return Err(EncodeError::TooMany(n, MUSCLES_PER_SENSOR_FRAME));
        }
        let used = HEADER + MUSCLE_BYTES * n + if elbow.is_some() { 4 } else { 0 } + TRAILER;
        let Some(len) = fd_length(used) else {
            // six muscles leave no room for the elbow: it goes in a frame of its own
            return Err(EncodeError::TooMany(n, MUSCLES_PER_SENSOR_FRAME - 1));
        };
        let mut f = Frame::new(SENSOR_ID_BASE + u16::from(frame), len);
        self.header(
            &mut f,
            cycle,
            n as u8 | if elbow.is_some() { 0x80 } else { 0 },
        );
        for (i, s) in muscles.iter().enumerate() {
            let o = HEADER + MUSCLE_BYTES * i;
            let p = s
                .position_counts
                .clamp(-(1 << 23), (1 << 23) - 1)
                .to_le_bytes();
            f.data[o..o + 3].copy_from_slice(&p[..3]);
            f.data[o + 3..o + 5].copy_from_slice(&s.velocity.to_le_bytes());
            f.data[o + 5..o + 7].copy_from_slice(&s.force.to_le_bytes());
            f.data[o + 7] = s.status;
        }
        if let Some(e) = elbow {
            let o = HEADER + MUSCLE_BYTES * n;
            f.data[o..o + 4].copy_from_slice(&e.to_le_bytes());
        }
        f.seal(&self.key);
        Ok(f)
    }
}

/// Why a frame was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reject {
    /// Not a CAN FD length, or too short for its kind.
    Length,
    /// The CRC does not match: corrupted.
    Crc,
    /// The CRC matches but the MAC does not: made without the bus's key (forged).
    Mac,
    /// An id nobody sends, or one this receiver does not take (the gateway hears no SYNC or
    /// COMMAND, the drivers no SENSORS: another node sending them is a fault).
    Unknown,
    /// The same alive counter as the last accepted frame of that id (a repeat or replay), or
    /// a second frame of that id for the same cycle.
    Repeated,
    /// A frame for another cycle than the one expected, or a SYNC older than the last.
    Stale,
    /// A SYNC more than [`SYNC_WINDOW`] cycles ahead of the last: a forged or corrupted cycle
    /// that would otherwise make every later frame stale.
    Future,
    /// An alive counter more than [`MAX_COUNTER_DELTA`] ahead of the last (E2E profile 5's
    /// wrong sequence): not the sender's next frame.
    Sequence,
    /// Well-formed but impossible content (a count beyond the frame).
    Malformed,
}

/// Rejections by reason, and frames lost between accepted ones (alive-counter gaps).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub accepted: u64,
    pub length: u64,
    pub crc: u64,
    /// Frames whose MAC did not hold: made without the bus's key.
    pub mac: u64,
    pub unknown: u64,
    pub repeated: u64,
    pub stale: u64,
    pub future: u64,
    pub sequence: u64,
    pub malformed: u64,
    /// Frames the alive counters say were skipped (lost on the bus or by a sender).
    pub lost: u64,
    /// Times the receiver took a new base after consistent rejections (the sender restarted).
    pub resyncs: u64,
}

impl Counters {
    #[must_use]
    pub fn rejected(&self) -> u64 {
        self.length
            + self.crc
            + self.mac
            + self.unknown
            + self.repeated
            + self.stale
            + self.future
            + self.sequence
            + self.malformed
    }

    fn count(&mut self, r: Reject) {
        match r {
            Reject::Length => self.length += 1,
            Reject::Crc => self.crc += 1,
            Reject::Mac => self.mac += 1,
            Reject::Unknown => self.unknown += 1,
            Reject::Repeated => self.repeated += 1,
            Reject::Stale => self.stale += 1,
            Reject::Future => self.future += 1,
            Reject::Sequence => self.sequence += 1,
            Reject::Malformed => self.malformed += 1,
        }
    }
}

/// The largest step of an alive counter that is still the sender's next frame: up to two
/// frames lost between (E2E profile 5's MaxDeltaCounter).
pub const MAX_COUNTER_DELTA: u8 = 3;

/// The largest step of the SYNC's cycle: up to 63 SYNCs lost between. A SYNC further ahead
/// is refused, so that one well-formed frame with a wild cycle cannot make every later frame
/// stale.
pub const SYNC_WINDOW: u32 = 64;

/// Consecutive rejections that make a receiver take a new base: this many frames of an id
/// whose counters are out of sequence but follow each other, or SYNCs out of the window whose
/// cycles follow each other (the sender started anew: another run, a restarted gateway).
/// Forged or corrupted frames make no such run.
pub const RESYNC_AFTER: u8 = 8;

/// A sender that starts anew (a restarted gateway) counts its SYNCs from cycle 0: a run of
/// SYNCs behind the last one is a new base only if it is this near the beginning. Behind the
/// last SYNC and further from 0 it is old frames again (replayed, or held back on the way),
/// however they follow each other.
pub const RESTART_HORIZON: u32 = SYNC_WINDOW + RESYNC_AFTER as u32;

/// Which frames a receiver takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The gateway: the drivers' SENSORS.
    Gateway,
    /// The drivers: the gateway's SYNC and COMMAND.
    Drivers,
    /// Every id (tools, tests).
    Any,
}

impl Role {
    fn takes(self, id: u16) -> bool {
        match self {
            Self::Gateway => id != SYNC_ID && id != COMMAND_ID,
            Self::Drivers => id == SYNC_ID || id == COMMAND_ID,
            Self::Any => true,
        }
    }
}

const SLOTS: usize = 1 + 1 + MAX_SENSOR_FRAMES;

/// Runs of rejected values each the one before plus one (counters, cycles): two candidates,
/// so that a sender's run survives the forged or stray frames interleaved with it (each of
/// those starts a run of its own in the other candidate, and goes no further).
#[derive(Debug, Clone, Copy, Default)]
struct Runs<T> {
    /// (the run's last value, its length).
    candidates: [Option<(T, u8)>; 2],
    /// The candidate extended or started last (the other is replaced first on a tie).
    last: usize,
}

impl<T: Copy> Runs<T> {
    /// Takes a rejected value; the length of the run it belongs to.
    fn extend(&mut self, value: T, follows: impl Fn(T, T) -> bool) -> u8 {
        for (i, c) in self.candidates.iter_mut().enumerate() {
            if let Some((prev, k)) = *c
                && follows(prev, value)
            {
                let k = k.saturating_add(1);
                *c = Some((value, k));
                self.last = i;
                return k;
            }
        }
        // a new run replaces the shorter candidate (on a tie the one not touched last)
        let i = match self.candidates {
            [None, _] => 0,
            [_, None] => 1,
            [Some((_, a)), Some((_, b))] if a == b => 1 - self.last,
            [Some((_, a)), Some((_, b))] => usize::from(b < a),
        };
        self.candidates[i] = Some((value, 1));
        self.last = i;
        1
    }
}

/// What a receiver keeps of one id.
#[derive(Debug, Clone, Copy, Default)]
struct Track {
    alive: Option<u8>,
    /// The cycle of the last accepted frame (one frame of an id per cycle).
    cycle: Option<u32>,
    /// Frames rejected for their counter since the last accepted one, in runs of counters
    /// each the one before plus one.
    out_of_sequence: Runs<u8>,
}

/// Checks and decodes frames; one per receiving node.
#[derive(Debug, Clone)]
pub struct Receiver {
    role: Role,
    key: BusKey,
    tracks: [Track; SLOTS],
    /// The last accepted SYNC's cycle.
    synced: Option<u32>,
    /// SYNCs rejected for their cycle since the last accepted one, in runs of cycles each the
    /// one before plus one.
    sync_run: Runs<u32>,
    counters: Counters,
}

impl Default for Receiver {
    fn default() -> Self {
        Self::new()
    }
}

impl Receiver {
    /// A receiver of every id (tools and tests; a node takes [`Receiver::for_role`]).
    #[must_use]
    pub fn new() -> Self {
        Self::for_role(Role::Any)
    }

    /// A receiver of `role` under the public key ([`BusKey::public`]).
    #[must_use]
    pub fn for_role(role: Role) -> Self {
        Self::keyed(role, BusKey::public())
    }

    /// A receiver of `role` that takes only frames sealed under `key`.
    #[must_use]
    pub fn keyed(role: Role, key: BusKey) -> Self {
        Self {
            role,
            key,
            tracks: [Track::default(); SLOTS],
            synced: None,
            sync_run: Runs::default(),
            counters: Counters::default(),
        }
    }

    #[must_use]
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Forgets the alive counters and cycles (after the sender restarted, or the bus came
    /// back).
    pub fn resynchronise(&mut self) {
        self.tracks = [Track::default(); SLOTS];
        self.synced = None;
        self.sync_run = Runs::default();
    }

    /// Takes the data frames of the current cycle again (the gateway's repeated SYNC: the
    /// drivers sample and send them anew).
    pub fn take_cycle_again(&mut self) {
        for t in &mut self.tracks[2..] {
            t.cycle = None;
        }
    }

    /// Checks a frame. `expected_cycle`: the cycle a SENSORS or COMMAND frame must belong to
    /// (`None`: any). A SYNC is checked against the last accepted one: not older, at most
    /// [`SYNC_WINDOW`] ahead. Accepted frames update the receiver; rejected frames are counted
    /// and leave no trace (but the runs that end in a resynchronisation).
    pub fn accept(
        &mut self,
        frame: &Frame,
        expected_cycle: Option<u32>,
    ) -> Result<Message, Reject> {
        let r = self.check(frame, expected_cycle);
        match r {
            Ok(_) => self.counters.accepted += 1,
            Err(e) => self.counters.count(e),
        }
        r
    }

    fn check(&mut self, frame: &Frame, expected_cycle: Option<u32>) -> Result<Message, Reject> {
        let n = usize::from(frame.len);
        if !FD_LENGTHS.contains(&n) || n < HEADER + TRAILER {
            return Err(Reject::Length);
        }
        let s = slot(frame.id).ok_or(Reject::Unknown)?;
        let d = &frame.data[..n];
        let crc = u16::from_le_bytes([d[n - 2], d[n - 1]]);
        if crc != crc_of(frame.id, &d[..n - 2]) {
            return Err(Reject::Crc);
        }
        // before its content counts for anything (a cycle, a counter, a run to a new base)
        if !frame.mac_matches(&self.key) {
            return Err(Reject::Mac);
        }
        let d = &d[..n - MAC_BYTES];
        if !self.role.takes(frame.id) {
            return Err(Reject::Unknown);
        }
        let cycle = u32::from_le_bytes([d[0], d[1], d[2], d[3]]);
        let alive = d[4];
        let message = decode(frame.id, cycle, d)?;
        if frame.id == SYNC_ID {
            self.check_sync_cycle(cycle)?;
        } else if let Some(expected) = expected_cycle
            && cycle != expected
        {
            return Err(Reject::Stale);
        }
        let t = self.tracks[s];
        let mut lost = 0;
        match t.alive {
            Some(last) if last == alive => return Err(Reject::Repeated),
            Some(last) => {
                let delta = alive.wrapping_sub(last);
                if delta > MAX_COUNTER_DELTA {
                    let run = self.tracks[s]
                        .out_of_sequence
                        .extend(alive, |prev, a| a == prev.wrapping_add(1));
                    if run < RESYNC_AFTER {
                        return Err(Reject::Sequence);
                    }
                    self.counters.resyncs += 1;
                } else {
                    lost = u64::from(delta - 1);
                }
            }
            None => {}
        }
        // one frame of an id per cycle (a SYNC may come again for its cycle: the gateway's
        // repeat on a lost link)
        if frame.id != SYNC_ID && t.cycle == Some(cycle) {
            return Err(Reject::Repeated);
        }
        self.counters.lost += lost;
        self.tracks[s] = Track {
            alive: Some(alive),
            cycle: Some(cycle),
            out_of_sequence: Runs::default(),
        };
        if frame.id == SYNC_ID {
            self.synced = Some(cycle);
            self.sync_run = Runs::default();
        }
        Ok(message)
    }

    /// A SYNC's cycle: time never goes back (an older one is a replay or late), and it does
    /// not jump beyond the window (a forged or wild one). The same cycle again is the
    /// gateway's repeat. After [`RESYNC_AFTER`] rejected SYNCs whose cycles follow each other
    /// the sender has started anew: their cycle is taken (behind the last one, only within
    /// [`RESTART_HORIZON`] of cycle 0).
    fn check_sync_cycle(&mut self, cycle: u32) -> Result<(), Reject> {
        let Some(last) = self.synced else {
            return Ok(());
        };
        let verdict = if cycle < last {
            if cycle > RESTART_HORIZON {
                return Err(Reject::Stale);
            }
            Reject::Stale
        } else if cycle - last > SYNC_WINDOW {
            Reject::Future
        } else {
            return Ok(());
        };
        let run = self
            .sync_run
            .extend(cycle, |prev, c| c == prev.wrapping_add(1));
        if run >= RESYNC_AFTER {
            self.counters.resyncs += 1;
            self.tracks = [Track::default(); SLOTS];
            return Ok(());
        }
        Err(verdict)
    }
}

/// A checked frame's content.
fn decode(id: u16, cycle: u32, d: &[u8]) -> Result<Message, Reject> {
    let n = d.len();
    Ok(match id {
        SYNC_ID => Message::Sync { cycle },
        COMMAND_ID => {
            let count = usize::from(d[5]);
            if count > MAX_MUSCLES || HEADER + 2 * count + 2 > n {
                return Err(Reject::Malformed);
            }
            let mut voltage = [NO_COMMAND; MAX_MUSCLES];
            for (i, v) in voltage.iter_mut().enumerate().take(count) {
                *v = i16::from_le_bytes([d[HEADER + 2 * i], d[HEADER + 2 * i + 1]]);
            }
            Message::Command {
                cycle,
                count: count as u8,
                voltage,
            }
        }
        _ => {
            let count = usize::from(d[5] & 0x7f);
            let has_elbow = d[5] & 0x80 != 0;
            if count > MUSCLES_PER_SENSOR_FRAME
                || HEADER + MUSCLE_BYTES * count + if has_elbow { 4 } else { 0 } + 2 > n
            {
                return Err(Reject::Malformed);
            }
            let mut muscles = [MuscleSample::default(); MUSCLES_PER_SENSOR_FRAME];
            for (i, m) in muscles.iter_mut().enumerate().take(count) {
                let o = HEADER + MUSCLE_BYTES * i;
                let sign = if d[o + 2] & 0x80 != 0 { 0xff } else { 0 };
                m.position_counts = i32::from_le_bytes([d[o], d[o + 1], d[o + 2], sign]);
                m.velocity = i16::from_le_bytes([d[o + 3], d[o + 4]]);
                m.force = i16::from_le_bytes([d[o + 5], d[o + 6]]);
                m.status = d[o + 7];
            }
            let elbow = has_elbow.then(|| {
                let o = HEADER + MUSCLE_BYTES * count;
                i32::from_le_bytes([d[o], d[o + 1], d[o + 2], d[o + 3]])
            });
            Message::Sensors {
                cycle,
                frame: (id - SENSOR_ID_BASE) as u8,
                count: count as u8,
                muscles,
                elbow,
            }
        }
    })
}

/// Bit rates of a CAN FD bus with bit-rate switching.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusRates {
    pub arbitration_bps: f64,
    pub data_bps: f64,
}

/// Worst-case time on the bus of one CAN FD frame with an 11-bit id and bit-rate switching.
///
/// Arbitration phase (nominal rate): SOF, 11 id bits, RRS, IDE, FDF, res, BRS (17 bits) with
/// worst-case stuffing (one per four bits); then ACK slot, ACK delimiter, EOF and intermission
/// (12 bits). Data phase (data rate): ESI, 4 DLC bits, the payload, the 4-bit stuff count, the
/// CRC (17 bits up to 16 bytes, 21 above) with its fixed stuff bits, the CRC delimiter, plus
/// worst-case dynamic stuffing of ESI..payload.
#[must_use]
pub fn frame_time_s(payload_bytes: usize, rates: BusRates) -> f64 {
    let arbitration = 17.0 + (17.0f64 / 4.0).ceil() + 12.0;
    let stuffed = 1.0 + 4.0 + 8.0 * payload_bytes as f64;
    let crc = if payload_bytes <= 16 { 17.0 } else { 21.0 };
    let fixed_stuff = (crc / 4.0f64).ceil() + 1.0;
    let data = stuffed + (stuffed / 4.0).ceil() + 4.0 + crc + fixed_stuff + 1.0;
    arbitration / rates.arbitration_bps + data / rates.data_bps
}

/// Bus time per cycle and load at a cycle period, for `muscles` muscles (with or without the
/// elbow potentiometer): one SYNC, one COMMAND, the SENSORS frames.
#[must_use]
pub fn bus_load(muscles: usize, with_elbow: bool, rates: BusRates, cycle_s: f64) -> (f64, f64) {
    let mut t = frame_time_s(HEADER + TRAILER, rates);
    t += frame_time_s(
        fd_length(HEADER + 2 * muscles + TRAILER).unwrap_or(64),
        rates,
    );
    let (plan, frames) = sensor_frame_plan(muscles, with_elbow);
    for &(n, elbow) in &plan[..frames] {
        t += frame_time_s(
            fd_length(HEADER + MUSCLE_BYTES * n + if elbow { 4 } else { 0 } + TRAILER)
                .unwrap_or(64),
            rates,
        );
    }
    (t, t / cycle_s)
}

/// How the muscles and the elbow are split over sensor frames: (muscles, carries the elbow)
/// per frame, in order, and the number of frames. Six muscles per frame; the elbow rides on
/// the last frame if it has room, else in one more. No allocation.
#[must_use]
pub fn sensor_frame_plan(
    muscles: usize,
    with_elbow: bool,
) -> ([(usize, bool); MAX_SENSOR_FRAMES], usize) {
    let muscles = muscles.min(MAX_MUSCLES);
    let mut plan = [(0, false); MAX_SENSOR_FRAMES];
    let mut n = muscles.div_ceil(MUSCLES_PER_SENSOR_FRAME);
    for (k, p) in plan.iter_mut().enumerate().take(n) {
        *p = (
            (muscles - k * MUSCLES_PER_SENSOR_FRAME).min(MUSCLES_PER_SENSOR_FRAME),
            false,
        );
    }
    if with_elbow {
        if n > 0 && plan[n - 1].0 < MUSCLES_PER_SENSOR_FRAME {
            plan[n - 1].1 = true;
        } else {
            plan[n] = (0, true);
            n += 1;
        }
    }
    (plan, n)
}

#[cfg(test)]
mod tests;
