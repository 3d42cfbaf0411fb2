//! magtrack-physics: the dual-dipole model of Bevilacqua, Biancalana & Dancheva, its analytic
//! Jacobians, the 15- and 9-parameter Levenberg–Marquardt fits, the first-point lock, tracking,
//! structure (QR), precision (SVD), gaze and torsion, uncertainties and statistics. Pure, no I/O.
//!
//! Units at this API are the paper's: positions in mm, fields in µT, moments in mA·m²,
//! angles in rad unless a name says otherwise.

pub mod calibration;
pub mod config;
pub mod error;
pub mod fit;
pub mod gaze;
pub mod lock;
pub mod model;
pub mod rotation;
pub mod solver;
pub mod stats;
pub mod structure;
pub mod track;
pub mod uncertainty;

pub use config::{Assembly, Config, ReferencePose, SensorArray};
pub use error::Error;
pub use fit::{Fit9, Fit15, FitOptions, FitReport, Solver, fit9, fit15};
pub use gaze::{GazeReference, GazeResult};
pub use lock::{LockOptions, LockOutcome, Locker};
pub use model::{DIPOLE_CONSTANT, DualDipole, Geometry, RigidPose};
pub use rotation::EulerZxz;
pub use structure::{Precision, Structure};
pub use track::{Estimate, FitMode, Status, Tracker, TrackerOptions};

/// A three-vector of f64, the currency of this crate.
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 3×3 matrix of f64.
pub type Mat3 = nalgebra::Matrix3<f64>;
