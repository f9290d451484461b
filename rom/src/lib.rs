//! # rom — the DE-ROM core
//!
//! Turns a binned DEM run ([`dem::Dataset`]) into a reduced-order model of the blender's
//! velocity field and mixing output, after Rogers, Hashemi & Ierapetritou (AIChE J. 60 (2014)
//! 3184, "Discrete element reduced-order modeling of dynamic particulate systems"):
//!
//! 1. Savitzky–Golay smoothing in time within each constant-rpm segment ([`savgol`]);
//! 2. PCA by thin SVD of each velocity component, `Z = T P' + ε` (Eq. 6) ([`pca`]);
//! 3. ordinary Kriging from the inputs to every PC score and to the RSD (Eqs. 1–5) ([`kriging`]);
//! 4. PLS of the RSD on the leading scores (Eq. 9) ([`pls`]);
//! 5. reconstruction `Z_new = T_pred P'` (Eq. 7) ([`model`]);
//! 6. k-fold, leave-one-segment-out and leave-one-campaign-out cross-validation ([`cv`]),
//!    each error beside the noise floor of its targets ([`noise`]);
//! 7. the transport fields the PBM moves particles with ([`transport`]);
//! 8. the Kriging uncertainty as an ensemble of score draws ([`uncertainty`]).
//!
//! The datasets come from the `dem` crate; the [`model::Predictor`] serves them to the PBM
//! through [`field::VelocityField`].
#![warn(missing_docs)]
#![deny(clippy::float_cmp)]

pub mod blob;
pub mod cv;
pub mod error;
pub mod kriging;
pub mod mat_serde;
pub mod model;
pub mod noise;
pub mod pca;
pub mod pls;
pub mod savgol;
pub mod smoothing;
pub mod transport;
pub mod uncertainty;

pub use error::{Result, RomError};
