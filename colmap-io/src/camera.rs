//! Camera models exactly as COLMAP's `sensor/models.h` defines them: ids, names, parameter order.
//!
//! A [`Camera`] is the `cameras.{bin,txt}` / `cameras` table row: an id, a model, the image size and the
//! model's parameters in COLMAP's order.

use serde::Serialize;

/// Every camera model COLMAP 3.8 and 4.x define, with COLMAP's numeric id as discriminant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(into = "&'static str")]
#[allow(missing_docs)]
pub enum CameraModel {
    SimplePinhole = 0,
    Pinhole = 1,
    SimpleRadial = 2,
    Radial = 3,
    OpenCv = 4,
    OpenCvFisheye = 5,
    FullOpenCv = 6,
    Fov = 7,
    SimpleRadialFisheye = 8,
    RadialFisheye = 9,
    ThinPrismFisheye = 10,
    RadTanThinPrismFisheye = 11,
    SimpleDivision = 12,
    Division = 13,
    SimpleFisheye = 14,
    Fisheye = 15,
    Eucm = 16,
    Equirectangular = 17,
}

/// (model, COLMAP name, parameter names in COLMAP's order).
const MODELS: [(CameraModel, &str, &[&str]); 18] = [
    (
        CameraModel::SimplePinhole,
        "SIMPLE_PINHOLE",
        &["f", "cx", "cy"],
    ),
    (CameraModel::Pinhole, "PINHOLE", &["fx", "fy", "cx", "cy"]),
    (
        CameraModel::SimpleRadial,
        "SIMPLE_RADIAL",
        &["f", "cx", "cy", "k"],
    ),
    (
        CameraModel::Radial,
        "RADIAL",
        &["f", "cx", "cy", "k1", "k2"],
    ),
    (
        CameraModel::OpenCv,
        "OPENCV",
        &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"],
    ),
    (
        CameraModel::OpenCvFisheye,
        "OPENCV_FISHEYE",
        &["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"],
    ),
    (
        CameraModel::FullOpenCv,
        "FULL_OPENCV",
        &[
            "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6",
        ],
    ),
    (CameraModel::Fov, "FOV", &["fx", "fy", "cx", "cy", "omega"]),
    (
        CameraModel::SimpleRadialFisheye,
        "SIMPLE_RADIAL_FISHEYE",
        &["f", "cx", "cy", "k"],
    ),
    (
        CameraModel::RadialFisheye,
        "RADIAL_FISHEYE",
        &["f", "cx", "cy", "k1", "k2"],
    ),
    (
        CameraModel::ThinPrismFisheye,
        "THIN_PRISM_FISHEYE",
        &[
            "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "sx1", "sy1",
        ],
    ),
    (
        CameraModel::RadTanThinPrismFisheye,
        "RAD_TAN_THIN_PRISM_FISHEYE",
        &[
            "fx", "fy", "cx", "cy", "k0", "k1", "k2", "k3", "k4", "k5", "p0", "p1", "s0", "s1",
            "s2", "s3",
        ],
    ),
    (
        CameraModel::SimpleDivision,
        "SIMPLE_DIVISION",
        &["f", "cx", "cy", "k"],
    ),
    (
        CameraModel::Division,
        "DIVISION",
        &["fx", "fy", "cx", "cy", "k"],
    ),
    (
        CameraModel::SimpleFisheye,
        "SIMPLE_FISHEYE",
        &["f", "cx", "cy"],
    ),
    (CameraModel::Fisheye, "FISHEYE", &["fx", "fy", "cx", "cy"]),
    (
        CameraModel::Eucm,
        "EUCM",
        &["fx", "fy", "cx", "cy", "alpha", "beta"],
    ),
    (CameraModel::Equirectangular, "EQUIRECTANGULAR", &["w", "h"]),
];

impl CameraModel {
    /// All models, in id order.
    pub fn all() -> impl Iterator<Item = CameraModel> {
        MODELS.iter().map(|m| m.0)
    }
    /// COLMAP's numeric model id.
    pub fn id(self) -> i32 {
        self as i32
    }
    /// The model for a COLMAP id, `None` for an id COLMAP does not define.
    pub fn from_id(id: i64) -> Option<CameraModel> {
        MODELS.iter().map(|m| m.0).find(|m| m.id() as i64 == id)
    }
    /// COLMAP's name, e.g. `"SIMPLE_RADIAL"`.
    pub fn name(self) -> &'static str {
        MODELS[self as usize].1
    }
    /// The model for a COLMAP name (exact, upper case as COLMAP writes it).
    pub fn from_name(name: &str) -> Option<CameraModel> {
        MODELS.iter().find(|m| m.1 == name).map(|m| m.0)
    }
    /// Parameter names in COLMAP's order.
    pub fn param_names(self) -> &'static [&'static str] {
        MODELS[self as usize].2
    }
    /// How many parameters the model has.
    pub fn num_params(self) -> usize {
        self.param_names().len()
    }
}

impl From<CameraModel> for &'static str {
    fn from(m: CameraModel) -> Self {
        m.name()
    }
}

impl std::fmt::Display for CameraModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One camera (intrinsics) as COLMAP stores it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Camera {
    /// COLMAP's camera id.
    pub camera_id: u32,
    /// The model.
    pub model: CameraModel,
    /// Image width in pixels.
    pub width: u64,
    /// Image height in pixels.
    pub height: u64,
    /// The model's parameters in COLMAP's order (`model.num_params()` of them).
    pub params: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_names_and_counts_match_colmap() {
        for (i, m) in CameraModel::all().enumerate() {
            assert_eq!(m.id() as usize, i);
            assert_eq!(CameraModel::from_id(i as i64), Some(m));
            assert_eq!(CameraModel::from_name(m.name()), Some(m));
        }
        assert_eq!(CameraModel::from_id(18), None);
        assert_eq!(CameraModel::from_id(-1), None);
        assert_eq!(CameraModel::OpenCv.num_params(), 8);
        assert_eq!(CameraModel::FullOpenCv.num_params(), 12);
        assert_eq!(CameraModel::RadTanThinPrismFisheye.num_params(), 16);
        assert_eq!(
            CameraModel::from_name("SIMPLE_RADIAL"),
            Some(CameraModel::SimpleRadial)
        );
    }
}
