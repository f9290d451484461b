//! Serde for faer matrices as `{ nrows, ncols, data }` (column-major), the form every
//! matrix of a model file takes.

use faer::Mat;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

#[derive(Serialize, Deserialize)]
struct Raw {
    nrows: usize,
    ncols: usize,
    #[serde(with = "crate::blob")]
    data: Vec<f64>,
}

/// Serialize.
pub fn serialize<S: Serializer>(m: &Mat<f64>, s: S) -> Result<S::Ok, S::Error> {
    let data = (0..m.ncols())
        .flat_map(|j| (0..m.nrows()).map(move |i| m[(i, j)]))
        .collect();
    Raw {
        nrows: m.nrows(),
        ncols: m.ncols(),
        data,
    }
    .serialize(s)
}

/// Deserialize.
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Mat<f64>, D::Error> {
    let r = Raw::deserialize(d)?;
    if r.nrows.checked_mul(r.ncols) != Some(r.data.len()) {
        return Err(serde::de::Error::custom(
            "matrix data length differs from nrows x ncols",
        ));
    }
    Ok(Mat::from_fn(r.nrows, r.ncols, |i, j| {
        r.data[j * r.nrows + i]
    }))
}
