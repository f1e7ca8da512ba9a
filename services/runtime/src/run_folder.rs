//! Each run its own folder: a new one per run under `results/` (or the one the user names,
//! refused when it holds an earlier run), and `results/latest` a link to the newest.

use std::io;
use std::path::{Path, PathBuf};

/// The file whose presence says a folder holds a run.
pub const RUN_MARK: &str = "processes.json";

/// The name of the link to the newest run, beside the runs.
pub const LATEST: &str = "latest";

/// Why a run's folder cannot be had.
#[derive(Debug, thiserror::Error)]
pub enum RunFolderError {
    #[error(
        "{}: holds an earlier run ({RUN_MARK}): give a new --out (each run its own folder), or leave --out out for one under results/",
        .0.display()
    )]
    HoldsARun(PathBuf),
    #[error("{}: {error}", dir.display())]
    Io { dir: PathBuf, error: io::Error },
}

fn io_error(dir: &Path) -> impl FnOnce(io::Error) -> RunFolderError + '_ {
    move |source| RunFolderError::Io {
        dir: dir.to_owned(),
        error: source,
    }
}

/// A new folder `<results>/<stamp>-<label>` (with `-2`, `-3`, ... when taken), made
/// exclusively, so that two runs started in the same second get two folders.
///
/// # Errors
/// `results` cannot be made, or a folder in it cannot.
pub fn new_run_folder(results: &Path, stamp: &str, label: &str) -> Result<PathBuf, RunFolderError> {
    std::fs::create_dir_all(results).map_err(io_error(results))?;
    let base = format!("{stamp}-{label}");
    for n in 1u32.. {
        let dir = if n == 1 {
            results.join(&base)
        } else {
            results.join(format!("{base}-{n}"))
        };
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < 10_000 => {}
            Err(e) => return Err(io_error(&dir)(e)),
        }
    }
    unreachable!("the loop returns")
}

/// The folder the user named: made when missing; refused when it holds an earlier run.
///
/// # Errors
/// [`RunFolderError::HoldsARun`], or a folder that cannot be made.
pub fn claim_run_folder(dir: &Path) -> Result<(), RunFolderError> {
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    if dir.join(RUN_MARK).exists() {
        return Err(RunFolderError::HoldsARun(dir.to_owned()));
    }
    Ok(())
}

/// `<results>/latest` made a link to `run` (one of its folders), replaced atomically.
///
/// # Errors
/// The link cannot be made (a `latest` that is a real folder, of an earlier version, is left
/// alone and reported).
pub fn mark_latest(results: &Path, run: &Path) -> io::Result<()> {
    let name = run
        .file_name()
        .ok_or_else(|| io::Error::other("a run folder has a name"))?;
    let tmp = results.join(format!(".{LATEST}.{}", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(name, &tmp)?;
    std::fs::rename(&tmp, results.join(LATEST)).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

/// `YYYYMMDD-HHMMSS` of a Unix time (UTC).
#[must_use]
pub fn utc_stamp(unix_s: i64) -> String {
    let t = time::OffsetDateTime::from_unix_timestamp(unix_s)
        .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
    format!(
        "{:04}{:02}{:02}-{:02}{:02}{:02}",
        t.year(),
        u8::from(t.month()),
        t.day(),
        t.hour(),
        t.minute(),
        t.second()
    )
}

/// The files of the run's folder `dir` (`run-files/`), sorted by name: what a recording
/// attaches (none if the folder is not there; a file that cannot be read is left out).
#[must_use]
pub fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().is_file())
        .filter_map(|e| {
            let data = std::fs::read(e.path()).ok()?;
            Some((e.file_name().to_string_lossy().into_owned(), data))
        })
        .collect();
    files.sort();
    files
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_started_in_the_same_second_get_their_own_folders_and_latest_follows() {
        let tmp = tempfile::tempdir().unwrap();
        let results = tmp.path().join("results");
        let a = new_run_folder(&results, "20261217-010203", "ad-jfmf").unwrap();
        let b = new_run_folder(&results, "20261217-010203", "ad-jfmf").unwrap();
        assert_eq!(a.file_name().unwrap(), "20261217-010203-ad-jfmf");
        assert_eq!(b.file_name().unwrap(), "20261217-010203-ad-jfmf-2");
        std::fs::write(a.join(RUN_MARK), "{}").unwrap();
        mark_latest(&results, &a).unwrap();
        assert!(results.join(LATEST).join(RUN_MARK).exists());
        mark_latest(&results, &b).unwrap();
        assert_eq!(
            std::fs::read_link(results.join(LATEST)).unwrap(),
            Path::new("20261217-010203-ad-jfmf-2")
        );
        // a named folder that holds a run is refused; an empty one taken
        let e = claim_run_folder(&a).unwrap_err().to_string();
        assert!(e.contains("holds an earlier run"), "{e}");
        claim_run_folder(&b).unwrap();
        claim_run_folder(&tmp.path().join("new/deeper")).unwrap();
    }

    #[test]
    fn the_stamp_is_the_utc_date_and_time() {
        assert_eq!(utc_stamp(0), "19700101-000000");
        assert_eq!(utc_stamp(1_797_469_323), "20261217-010203");
    }
}
