//! `results.json`: the rows of runs (`anthrob experiment`, `anthrob report`), written and read
//! through one type; `schema` says which version a file is. A number that is not one (a hold
//! the run did not reach, an error of a run that left the bound) is `null`.

use controllers::ControllerKind;
use serde::{Deserialize, Serialize};

use crate::RunResult;
use crate::run::LearningCounts;

/// A `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultsFile {
    /// [`ResultsFile::SCHEMA`] when written by this version.
    pub schema: u32,
    /// The trajectory's name.
    pub trajectory: String,
    pub runs: Vec<ResultRow>,
}

/// One run's row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultRow {
    pub robot: String,
    pub controller: ControllerKind,
    /// The trajectory cycle (1 = the first; the adaptive controllers carry their weights).
    pub cycle: u32,
    #[serde(with = "nan_as_null")]
    pub mean_error_rad: f64,
    #[serde(with = "nan_as_null")]
    pub max_error_rad: f64,
    /// Per held pose, in the trajectory's order.
    #[serde(with = "nans_as_nulls")]
    pub steady_state_error_rad: Vec<f64>,
    /// The elbow's part of it (empty without an elbow).
    #[serde(with = "nans_as_nulls")]
    pub elbow_steady_state_error_rad: Vec<f64>,
    pub held_poses: Vec<String>,
    pub stable: bool,
    /// Why it is not stable.
    pub reason: Option<String>,
    #[serde(with = "nan_as_null")]
    pub max_force_n: f64,
    pub qp_solves: u64,
    pub qp_unreachable: u64,
    /// The trajectory time of the first unreachable step.
    pub qp_first_unreachable_s: Option<f64>,
    pub qp_failed: u64,
    #[serde(with = "nan_as_null")]
    pub joint_weight_norm: f64,
    #[serde(with = "nan_as_null")]
    pub muscle_weight_norm: f64,
    /// What learning the muscle lengths online did (none when it was off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub online_learning: Option<LearningCounts>,
}

impl ResultRow {
    /// The row of a run.
    #[must_use]
    pub fn of(r: &RunResult) -> Self {
        Self {
            robot: r.robot.clone(),
            controller: r.controller,
            cycle: r.cycle,
            mean_error_rad: r.mean_error_rad,
            max_error_rad: r.max_error_rad,
            steady_state_error_rad: r.steady_state_error_rad.clone(),
            elbow_steady_state_error_rad: r.elbow_steady_state_error_rad.clone(),
            held_poses: r.hold_names.clone(),
            stable: r.stable,
            reason: r.reason.clone(),
            max_force_n: r.max_force_n,
            qp_solves: r.qp.solves,
            qp_unreachable: r.qp.unreachable,
            qp_first_unreachable_s: r.qp.first_unreachable_s,
            qp_failed: r.qp.failed,
            joint_weight_norm: r.joint_weight_norm,
            muscle_weight_norm: r.muscle_weight_norm,
            online_learning: r.online_learning,
        }
    }
}

/// Why a `results.json` cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    #[error("not JSON of results: {0}")]
    Json(#[from] serde_json::Error),
    #[error(
        "no schema version: written before results.json was versioned (this build reads \
         version {})",
        ResultsFile::SCHEMA
    )]
    Unversioned,
    #[error(
        "schema version {found}, this build reads version {}",
        ResultsFile::SCHEMA
    )]
    Version { found: u64 },
}

impl ResultsFile {
    /// The version of `results.json` this build writes and reads. A change of a field's name,
    /// type or meaning is a new version.
    pub const SCHEMA: u32 = 1;

    /// The file of these runs on trajectory `trajectory`.
    #[must_use]
    pub fn of(trajectory: &str, runs: &[RunResult]) -> Self {
        Self {
            schema: Self::SCHEMA,
            trajectory: trajectory.to_owned(),
            runs: runs.iter().map(ResultRow::of).collect(),
        }
    }

    /// As the file holds it (with a newline at the end).
    ///
    /// # Errors
    /// Never for rows made by [`ResultRow::of`].
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self).map(|t| t + "\n")
    }

    /// The results of a `results.json`'s text, of this build's schema version.
    ///
    /// # Errors
    /// Not JSON, another version, or a field that is not a row's (named by serde).
    pub fn from_json(text: &str) -> Result<Self, ResultsError> {
        #[derive(Deserialize)]
        struct Versioned {
            schema: Option<u64>,
        }
        match serde_json::from_str::<Versioned>(text)?.schema {
            None => Err(ResultsError::Unversioned),
            Some(v) if v != u64::from(Self::SCHEMA) => Err(ResultsError::Version { found: v }),
            Some(_) => Ok(serde_json::from_str(text)?),
        }
    }
}

/// A number, `null` when it is none (NaN).
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    #[allow(clippy::trivially_copy_pass_by_ref)]
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// Numbers, each `null` when it is none (NaN).
mod nans_as_nulls {
    use serde::{Deserialize, Deserializer, Serializer};

    #[allow(clippy::ptr_arg)]
    pub fn serialize<S: Serializer>(v: &Vec<f64>, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| x.is_finite().then_some(*x)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?
            .into_iter()
            .map(|x| x.unwrap_or(f64::NAN))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(mean: f64, held: Vec<f64>) -> ResultRow {
        ResultRow {
            robot: "anthrob".into(),
            controller: ControllerKind::AdJfmf,
            cycle: 2,
            mean_error_rad: mean,
            max_error_rad: 0.04,
            steady_state_error_rad: held,
            elbow_steady_state_error_rad: vec![],
            held_poses: vec!["adduction".into(), "abduction".into()],
            stable: true,
            reason: None,
            max_force_n: 61.5,
            qp_solves: 3000,
            qp_unreachable: 2,
            qp_first_unreachable_s: Some(6.255),
            qp_failed: 0,
            joint_weight_norm: 1.5,
            muscle_weight_norm: 0.25,
            online_learning: None,
        }
    }

    #[test]
    fn results_read_back_as_written_a_missing_number_as_null() {
        let file = ResultsFile {
            schema: ResultsFile::SCHEMA,
            trajectory: "paper".into(),
            runs: vec![row(0.0121, vec![0.002, f64::NAN])],
        };
        let text = file.to_json().unwrap();
        assert!(text.contains("null"), "{text}");
        assert!(text.contains("\"controller\": \"ad-jfmf\""), "{text}");
        let back = ResultsFile::from_json(&text).unwrap();
        assert_eq!(back.to_json().unwrap(), text);
        assert!(back.runs[0].steady_state_error_rad[1].is_nan());
        assert_eq!(back.runs[0].mean_error_rad, 0.0121);
    }

    #[test]
    fn another_version_or_none_is_refused_with_what_it_is() {
        let text = ResultsFile::of("paper", &[]).to_json().unwrap();
        let e = ResultsFile::from_json(&text.replacen("\"schema\": 1", "\"schema\": 7", 1))
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "schema version 7, this build reads version 1"
        );
        assert!(matches!(
            ResultsFile::from_json("{\"runs\": []}"),
            Err(ResultsError::Unversioned)
        ));
        let e = ResultsFile::from_json("{\"schema\": 1, \"trajectory\": 3}").unwrap_err();
        assert!(e.to_string().contains("invalid type"), "{e}");
    }
}
