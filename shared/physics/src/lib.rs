//! magtrack-physics: the dual-magnet model of Bevilacqua, Biancalana & Dancheva (point dipoles, or
//! finite cylinders as dipole + l = 3 + l = 5 terms), its analytic Jacobians, the 15- and
//! 9-parameter Levenberg–Marquardt fits, the first-point lock, tracking, structure (QR), precision
//! (SVD), gaze and torsion, uncertainties and statistics, the exact field of real cylinders, and
//! the self-calibration of the sensors from tracking data.
//! Pure, no I/O.
//!
//! Units at this API are the paper's: positions in mm, fields in µT, moments in mA·m²,
//! angles in rad unless a name says otherwise.

/// The ambient field beyond uniform: a gradient estimated over the stream.
pub mod ambient;
pub mod calibration;
pub mod config;
pub mod cylinder;
/// Every fit's normalised residual and the field-disturbance flag.
pub mod disturbance;
pub mod error;
pub mod field_model;
/// One-Euro smoothing of poses (position, orientation on SO(3)), gaze and torsion.
pub mod filter;
pub mod finite;
pub mod fit;
pub mod gaze;
pub mod lock;
pub mod magnet;
pub mod model;
pub mod refine;
pub mod rotation;
pub mod solver;
pub mod stats;
pub mod structure;
pub mod track;
pub mod uncertainty;

pub use ambient::{AmbientModel, GradientEstimator};
pub use config::{Assembly, Config, ReferencePose, SensorArray};
pub use disturbance::{DisturbanceDetector, DisturbanceOptions};
pub use error::Error;
pub use field_model::{FieldModel, ModelName};
pub use fit::{Fit9, Fit15, FitOptions, FitReport, Solver, fit9, fit15};
pub use gaze::{GazeReference, GazeResult};
pub use lock::{LockOptions, LockOutcome, Locker};
pub use magnet::{Imperfection, MagnetSpec, Magnetisation, RealAssembly, RealMagnets};
pub use model::{DIPOLE_CONSTANT, DualDipole, Geometry, RigidPose};
pub use refine::{
    AxisReport, CorrectionKind, EXPLAINED_RESIDUAL_SIGMA, Excitation, ExcitationMeter, IDENTIFY_MAX_SAMPLES,
    Identification, IdentifyOptions, Progress as RefineProgress, RefineOptions, RefineQuality, Refinement,
    SensorRefinement, identify, refine,
};
pub use rotation::EulerZxz;
pub use structure::{Precision, Structure};
pub use track::{Estimate, FitMode, Status, Tracker, TrackerOptions};

/// A three-vector of f64, the currency of this crate.
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 3×3 matrix of f64.
pub type Mat3 = nalgebra::Matrix3<f64>;
