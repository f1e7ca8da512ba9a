//! What an exit code says, the same for every binary of the system: 0 done, 1 an internal
//! failure (or a run that failed), 2 bad input (a flag, a file or a field that is wrong), 130
//! interrupted (SIGINT or SIGTERM before the end). A binary marks the errors that are its
//! user's input with [`OrBadInput::bad_input`] and ends with [`exit`]; it reads its command
//! line with [`parse`], which ends its help with [`HELP`]. The supervisor reads its processes' codes with [`ExitStatus::from_code`].

use std::fmt;

/// What a process's exit code says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ExitStatus {
    /// It did what it was asked.
    Done,
    /// It could not, for a reason of its own or of the run (said on stderr).
    Failed,
    /// What it was given is wrong: a flag, a file or a field (named on stderr).
    BadInput,
    /// SIGINT or SIGTERM came before its end.
    Interrupted,
}

impl ExitStatus {
    /// Every status, in the order of their codes.
    pub const ALL: [Self; 4] = [Self::Done, Self::Failed, Self::BadInput, Self::Interrupted];

    /// Its exit code.
    #[must_use]
    pub const fn code(self) -> u8 {
        match self {
            Self::Done => 0,
            Self::Failed => 1,
            Self::BadInput => 2,
            Self::Interrupted => 130,
        }
    }

    /// The status of an exit code; None for a code no binary of the system gives (a panic's
    /// 101, a crash).
    #[must_use]
    pub fn from_code(code: i32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| i32::from(s.code()) == code)
    }

    /// What it means, in a few words.
    #[must_use]
    pub const fn meaning(self) -> &'static str {
        match self {
            Self::Done => "done",
            Self::Failed => "failed",
            Self::BadInput => "bad input",
            Self::Interrupted => "interrupted",
        }
    }
}

impl fmt::Display for ExitStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.code(), self.meaning())
    }
}

impl From<ExitStatus> for std::process::ExitCode {
    fn from(s: ExitStatus) -> Self {
        Self::from(s.code())
    }
}

/// The end of every binary's `--help`.
pub const HELP: &str = "Exit status: 0 done; 1 internal failure (or the run failed); 2 bad input \
(the flag, file or field that is wrong is named); 130 interrupted (SIGINT, SIGTERM).";

/// The command line, parsed as `P` with [`HELP`] at the end of its help and of every
/// subcommand's (a command line that is wrong: clap's message and exit 2).
#[must_use]
pub fn parse<P: clap::Parser>() -> P {
    fn with_help(c: clap::Command) -> clap::Command {
        c.after_help(HELP).mut_subcommands(with_help)
    }
    let matches = with_help(P::command()).get_matches();
    P::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
}

/// An error that is the user's input: the binary exits 2 on it. Its text is the error's.
#[derive(Debug)]
pub struct BadInput(pub anyhow::Error);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(&self.0, f)
    }
}

impl std::error::Error for BadInput {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.0.source()
    }
}

/// Marks an error as the user's input.
pub trait OrBadInput<T> {
    /// The error, if any, as bad input (exit 2).
    ///
    /// # Errors
    /// The error it was, marked.
    fn bad_input(self) -> anyhow::Result<T>;
}

impl<T, E: Into<anyhow::Error>> OrBadInput<T> for Result<T, E> {
    fn bad_input(self) -> anyhow::Result<T> {
        self.map_err(|e| anyhow::Error::new(BadInput(e.into())))
    }
}

/// An error as bad input (exit 2).
#[must_use]
pub fn bad_input(e: impl Into<anyhow::Error>) -> anyhow::Error {
    anyhow::Error::new(BadInput(e.into()))
}

#[doc(hidden)]
pub use anyhow as __anyhow;

/// Returns a bad-input error (exit 2) made like `anyhow::anyhow!`'s.
#[macro_export]
macro_rules! bail_input {
    ($($t:tt)*) => {
        return Err($crate::bad_input($crate::__anyhow::anyhow!($($t)*)))
    };
}

/// What an error's exit status is: bad input where it, or an error it wraps, was marked so;
/// else a failure.
#[must_use]
pub fn status_of(e: &anyhow::Error) -> ExitStatus {
    if e.chain().any(<dyn std::error::Error>::is::<BadInput>) {
        ExitStatus::BadInput
    } else {
        ExitStatus::Failed
    }
}

/// The end of a binary's `main`: its own code, or its error said once on stderr (`NAME:
/// error: ...`, with what caused it) and its status's code.
#[must_use]
pub fn exit(name: &str, result: anyhow::Result<std::process::ExitCode>) -> std::process::ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("{name}: error: {e:#}");
            status_of(&e).into()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context as _;

    #[test]
    fn every_code_reads_back_and_the_others_are_none() {
        for s in ExitStatus::ALL {
            assert_eq!(ExitStatus::from_code(i32::from(s.code())), Some(s));
        }
        assert_eq!(ExitStatus::from_code(101), None, "a panic");
        assert_eq!(ExitStatus::BadInput.to_string(), "2 (bad input)");
        for s in ExitStatus::ALL {
            assert!(
                HELP.contains(&format!("{} {}", s.code(), s.meaning()))
                    || HELP.contains(&format!("{} internal", s.code()))
            );
        }
    }

    #[test]
    fn a_marked_error_is_bad_input_through_the_context_around_it() {
        let missing = std::fs::read("/no/such/file")
            .bad_input()
            .context("robot.toml");
        let e = missing.unwrap_err();
        assert_eq!(status_of(&e), ExitStatus::BadInput);
        // the OS error said once
        let text = format!("{e:#}");
        assert_eq!(text.matches("os error 2").count(), 1, "{text}");
        assert!(text.starts_with("robot.toml: "), "{text}");
        let internal = anyhow::anyhow!("the shared memory is full").context("publishing");
        assert_eq!(status_of(&internal), ExitStatus::Failed);
        let checked = |cycles: u32| -> anyhow::Result<u32> {
            if cycles == 0 {
                bail_input!("--cycles {cycles}: at least 1");
            }
            Ok(cycles)
        };
        let e = checked(0).unwrap_err();
        assert_eq!(status_of(&e), ExitStatus::BadInput);
        assert_eq!(e.to_string(), "--cycles 0: at least 1");
        assert_eq!(checked(3).unwrap(), 3);
    }
}
