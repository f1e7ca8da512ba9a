//! How `anthrob experiment` takes the muscle Jacobian from the learned model.

use controllers::Gains;
use muscle_model::MuscleModel;

/// How the controllers take the muscle Jacobian from the learned model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum JacobianKind {
    Difference,
    Exact,
}

impl JacobianKind {
    /// Whether these gains can run with it: learning online takes the exact derivative.
    pub fn check(self, gains: &Gains) -> anyhow::Result<()> {
        if self == Self::Difference && gains.online_learning.is_some() {
            exit_status::bail_input!(
                "learning the muscle lengths online takes the model's exact derivative: \
                 --jacobian difference cannot be used with it"
            );
        }
        Ok(())
    }

    /// The source of the Jacobian for gains [`Self::check`] took.
    pub fn of(self, model: &MuscleModel, gains: &Gains) -> Box<dyn controllers::MuscleJacobian> {
        match self {
            // settings out of range are refused by the gains file's check
            Self::Exact => controllers::muscle_source(model.clone(), gains)
                .unwrap_or_else(|_| Box::new(controllers::ExactJacobian(model.clone()))),
            Self::Difference => Box::new(model.clone()),
        }
    }
}
