//! One adapter between the calibration's problems and the `levenberg-marquardt` crate: a
//! problem gives its residuals and their Jacobian at any point, the adapter keeps the point
//! and hands the solver only finite values (a non-finite one makes it step back).

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt, MinimizationReport};
use nalgebra::storage::Owned;
use nalgebra::{DMatrix, DVector, Dyn};

/// A least-squares problem in unknowns `x`.
pub trait Residuals {
    fn residuals_at(&self, x: &DVector<f64>) -> Option<DVector<f64>>;
    fn jacobian_at(&self, x: &DVector<f64>) -> Option<DMatrix<f64>>;
}

/// The solver's view of `problem` at `x`.
struct Adapter<'a, P> {
    problem: &'a P,
    x: DVector<f64>,
}

impl<P: Residuals> LeastSquaresProblem<f64, Dyn, Dyn> for Adapter<'_, P> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        self.problem
            .residuals_at(&self.x)
            .filter(|r| r.iter().all(|v| v.is_finite()))
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        self.problem
            .jacobian_at(&self.x)
            .filter(|j| j.iter().all(|v| v.is_finite()))
    }
}

/// Levenberg-Marquardt on `problem` from `x0`, with the crate's default tolerances: the
/// solution and the solver's report.
pub fn minimize<P: Residuals>(
    problem: &P,
    x0: DVector<f64>,
) -> (DVector<f64>, MinimizationReport<f64>) {
    let (solved, report) = LevenbergMarquardt::new().minimize(Adapter { problem, x: x0 });
    (solved.x, report)
}
