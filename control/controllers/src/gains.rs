//! The gains file (TOML): every controller parameter, checked with errors naming the field.

use std::path::Path;

use serde::Deserialize;

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DscGains {
    pub lambda1_per_s: f64,
    pub lambda2_per_s: f64,
    pub lambda3_per_s: f64,
    /// K_d = kd_per_s H(alpha): damping at the same bandwidth on every axis.
    pub kd_per_s: f64,
    /// The same for the adaptive controllers (ad-jf, ad-mf, ad-jfmf).
    pub adaptive_kd_per_s: f64,
    pub mu1_s: f64,
    pub mu2_s: f64,
}

impl DscGains {
    /// The damping rate of `kind` (a DSC-family controller).
    #[must_use]
    pub fn kd_of(&self, kind: crate::ControllerKind) -> f64 {
        if kind.is_adaptive() {
            self.adaptive_kd_per_s
        } else {
            self.kd_per_s
        }
    }
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CfcGains {
    pub p_per_s2: f64,
    pub d_per_s: f64,
    pub force_bandwidth_rad_s: f64,
    pub force_damping_ratio: f64,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptationGains {
    pub centres_per_input: usize,
    pub input_range: [f64; 2],
    pub width: f64,
    pub joint_gamma: f64,
    pub muscle_gamma: f64,
    /// Sigma of eq. 17 for the joint networks (1/s).
    pub joint_sigma_damping: f64,
    /// Sigma of eq. 17 for the muscle networks (1/s).
    pub muscle_sigma_damping: f64,
    pub joint_rate_scale_rad_s: f64,
    pub muscle_rate_scale_m_s: f64,
    pub muscle_force_centre_n: f64,
    pub muscle_force_scale_n: f64,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverGains {
    pub a1: f64,
    pub a2: f64,
    pub epsilon_s: f64,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    pub high_level_every_cycles: u32,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Safety {
    pub max_joint_error_rad: f64,
    pub max_force_factor: f64,
}

/// All gains.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    pub dsc: DscGains,
    pub cfc: CfcGains,
    pub adaptation: AdaptationGains,
    pub observer: ObserverGains,
    pub schedule: Schedule,
    pub safety: Safety,
    /// Learning the muscle lengths on during control (off without the section; every field
    /// of it optional).
    #[serde(default)]
    pub online_learning: Option<muscle_model::online::OnlineSettings>,
}

/// Why a gains file could not be loaded.
pub type GainsError = config_file::FileError;

impl Gains {
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, GainsError> {
        let text = config_file::read(&path)?;
        Self::from_toml_str(&text, path)
    }

    pub fn from_toml_str(text: &str, file: impl AsRef<Path>) -> Result<Self, GainsError> {
        let g: Gains = config_file::parse(text, &file)?;
        g.check()
            .map_err(|(field, reason)| GainsError::invalid(&file, field, reason))?;
        Ok(g)
    }

    fn check(&self) -> Result<(), (String, String)> {
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err((
                    field.to_owned(),
                    format!("expected a positive number, got {v}"),
                ))
            }
        };
        let non_negative = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err((field.to_owned(), format!("expected a number >= 0, got {v}")))
            }
        };
        let d = &self.dsc;
        positive("dsc.lambda1_per_s", d.lambda1_per_s)?;
        positive("dsc.lambda2_per_s", d.lambda2_per_s)?;
        positive("dsc.lambda3_per_s", d.lambda3_per_s)?;
        non_negative("dsc.kd_per_s", d.kd_per_s)?;
        non_negative("dsc.adaptive_kd_per_s", d.adaptive_kd_per_s)?;
        positive("dsc.mu1_s", d.mu1_s)?;
        positive("dsc.mu2_s", d.mu2_s)?;
        let c = &self.cfc;
        non_negative("cfc.p_per_s2", c.p_per_s2)?;
        non_negative("cfc.d_per_s", c.d_per_s)?;
        positive("cfc.force_bandwidth_rad_s", c.force_bandwidth_rad_s)?;
        positive("cfc.force_damping_ratio", c.force_damping_ratio)?;
        let a = &self.adaptation;
        if !(2..=9).contains(&a.centres_per_input) {
            return Err((
                "adaptation.centres_per_input".into(),
                format!("expected 2 to 9, got {}", a.centres_per_input),
            ));
        }
        if !(a.input_range[0].is_finite()
            && a.input_range[1].is_finite()
            && a.input_range[0] < a.input_range[1])
        {
            return Err((
                "adaptation.input_range".into(),
                "expected [low, high] with low < high".into(),
            ));
        }
        positive("adaptation.width", a.width)?;
        non_negative("adaptation.joint_gamma", a.joint_gamma)?;
        non_negative("adaptation.muscle_gamma", a.muscle_gamma)?;
        non_negative("adaptation.joint_sigma_damping", a.joint_sigma_damping)?;
        non_negative("adaptation.muscle_sigma_damping", a.muscle_sigma_damping)?;
        positive(
            "adaptation.joint_rate_scale_rad_s",
            a.joint_rate_scale_rad_s,
        )?;
        positive("adaptation.muscle_rate_scale_m_s", a.muscle_rate_scale_m_s)?;
        if !a.muscle_force_centre_n.is_finite() {
            return Err((
                "adaptation.muscle_force_centre_n".into(),
                "expected a finite number".into(),
            ));
        }
        positive("adaptation.muscle_force_scale_n", a.muscle_force_scale_n)?;
        let o = &self.observer;
        positive("observer.a1", o.a1)?;
        positive("observer.a2", o.a2)?;
        positive("observer.epsilon_s", o.epsilon_s)?;
        if !(1..=100).contains(&self.schedule.high_level_every_cycles) {
            return Err((
                "schedule.high_level_every_cycles".into(),
                format!(
                    "expected 1 to 100, got {}",
                    self.schedule.high_level_every_cycles
                ),
            ));
        }
        positive(
            "safety.max_joint_error_rad",
            self.safety.max_joint_error_rad,
        )?;
        positive("safety.max_force_factor", self.safety.max_force_factor)?;
        if let Some(o) = &self.online_learning {
            o.check()
                .map_err(|e| (format!("online_learning.{}", e.field), e.to_string()))?;
        }
        Ok(())
    }
}
