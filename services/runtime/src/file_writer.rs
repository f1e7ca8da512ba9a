//! Files written off a loop that must not wait for the disk: the supervisor's snapshot of its
//! processes (`processes.json`) every second. A write and its `fsync` can block for hundreds of
//! milliseconds while the disk is busy (a build beside the run), longer than the supervisor's
//! processes wait for its status before they take it for gone. So a thread writes, and the
//! loop only offers: the newest text waits for the thread, and one offered while that slot is
//! taken is dropped (the next one is newer anyway).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

/// How a text reaches its file.
pub type WriteFn = fn(&Path, &str) -> std::io::Result<()>;

/// Writes `text` to `path` through a temporary file in its folder, `fsync` and a rename: a
/// reader (or a crash) sees the old file or the new one, never half of one.
///
/// # Errors
/// The folder cannot take the temporary file, or the write, sync or rename failed.
pub fn write_atomically(path: &Path, text: &str) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    tmp.write_all(text.as_bytes())?;
    tmp.as_file().sync_data()?;
    tmp.persist(path).map(drop).map_err(|e| e.error)
}

/// A file kept up to date by a thread of its own.
#[derive(Debug)]
pub struct BackgroundWriter {
    path: PathBuf,
    offers: Option<SyncSender<String>>,
    thread: Option<JoinHandle<()>>,
    /// The first failure, as text.
    failure: Arc<Mutex<Option<String>>>,
    dropped: u64,
}

impl BackgroundWriter {
    /// A writer of `path` by `write_atomically`.
    #[must_use]
    pub fn new(path: &Path) -> Self {
        Self::with(path, write_atomically)
    }

    /// A writer of `path` by `write` (a test's, to hold the thread).
    #[must_use]
    pub fn with(path: &Path, write: WriteFn) -> Self {
        // one text waits while one is written
        let (offers, texts): (SyncSender<String>, Receiver<String>) = sync_channel(1);
        let failure = Arc::new(Mutex::new(None));
        let thread = {
            let (path, failure) = (path.to_owned(), Arc::clone(&failure));
            std::thread::Builder::new()
                .name("file-writer".into())
                .spawn(move || {
                    for text in texts {
                        if let Err(e) = write(&path, &text) {
                            let mut f = failure
                                .lock()
                                .unwrap_or_else(std::sync::PoisonError::into_inner);
                            f.get_or_insert_with(|| e.to_string());
                        }
                    }
                })
                .ok()
        };
        Self {
            path: path.to_owned(),
            // without its thread every offer is dropped, and said as a failure
            offers: thread.is_some().then_some(offers),
            thread,
            failure,
            dropped: 0,
        }
    }

    /// Offers the file's next content; never waits. False when it was dropped (the thread is
    /// still at the one before).
    pub fn offer(&mut self, text: String) -> bool {
        let sent = match &self.offers {
            Some(o) => match o.try_send(text) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            },
            None => false,
        };
        self.dropped += u64::from(!sent);
        sent
    }

    /// The first write that failed, if one did (or why there is no writer thread).
    #[must_use]
    pub fn failure(&self) -> Option<String> {
        if self.thread.is_none() {
            return Some(format!("{}: no thread to write it", self.path.display()));
        }
        self.failure
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }

    /// Contents offered while the thread was still busy.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Waits for what was offered to be written; the first failure, if one.
    #[must_use]
    pub fn finish(mut self) -> Option<String> {
        self.offers = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.failure
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};

    static HOLD: AtomicBool = AtomicBool::new(true);
    static WRITING: AtomicBool = AtomicBool::new(false);

    /// A write that waits until the test lets it go.
    fn held(path: &Path, text: &str) -> std::io::Result<()> {
        WRITING.store(true, Ordering::SeqCst);
        while HOLD.load(Ordering::SeqCst) {
            std::thread::yield_now();
        }
        write_atomically(path, text)
    }

    #[test]
    fn an_offer_never_waits_for_the_disk_and_the_newest_accepted_text_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("processes.json");
        let mut w = BackgroundWriter::with(&path, held);
        assert!(w.offer("one".into()));
        // the thread is in its write, held
        while !WRITING.load(Ordering::SeqCst) {
            std::thread::yield_now();
        }
        assert!(w.offer("two".into()), "one waits while one is written");
        assert!(!w.offer("three".into()), "dropped, not waited for");
        assert_eq!(w.dropped(), 1);
        HOLD.store(false, Ordering::SeqCst);
        assert_eq!(w.finish(), None);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "two");
    }

    #[test]
    fn a_failed_write_is_said_once_and_the_rest_goes_on() {
        let w = {
            let mut w = BackgroundWriter::new(Path::new("/nonexistent-folder/processes.json"));
            assert!(w.offer("x".into()));
            w
        };
        let failure = w.finish().expect("the folder is not there");
        assert!(!failure.is_empty());
    }
}
