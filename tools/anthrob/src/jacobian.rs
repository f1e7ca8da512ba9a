//! How `anthrob experiment` takes the muscle Jacobian from the learned model.

use muscle_model::MuscleModel;

/// How the controllers take the muscle Jacobian from the learned model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum JacobianKind {
    Difference,
    Exact,
}

impl JacobianKind {
    pub fn of(self, model: &MuscleModel) -> Box<dyn controllers::MuscleJacobian> {
        match self {
            Self::Difference => Box::new(model.clone()),
            Self::Exact => Box::new(controllers::ExactJacobian(model.clone())),
        }
    }
}
