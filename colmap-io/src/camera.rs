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
    ///
    /// ```
    /// use colmap_io::CameraModel;
    /// let m = CameraModel::from_name("SIMPLE_RADIAL").unwrap();
    /// assert_eq!((m.id(), m.param_names()), (2, &["f", "cx", "cy", "k"][..]));
    /// assert_eq!(CameraModel::from_name("simple_radial"), None);
    /// ```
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

/// How a model carries a ray to its image plane, following the class hierarchy of COLMAP's `sensor/models.h`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Projection {
    /// Pinhole onto the normalized plane `(x/z, y/z)`, then an additive distortion there.
    Plane,
    /// Devernay and Faugeras' field-of-view model: a multiplicative radial factor on the normalized plane.
    Fov,
    /// Fitzgibbon's one-parameter division model (closed form both ways).
    Division,
    /// Equidistant fisheye (`theta = r`, COLMAP's `FisheyeFromNormal`), then an additive distortion there.
    Equidistant,
    /// Enhanced unified camera model (Khomutenko et al. 2018).
    Eucm,
    /// Full-sphere panorama: azimuth across the width, elevation down the height.
    Equirectangular,
}

impl CameraModel {
    fn projection(self) -> Projection {
        use CameraModel::*;
        match self {
            SimplePinhole | Pinhole | SimpleRadial | Radial | OpenCv | FullOpenCv => {
                Projection::Plane
            }
            Fov => Projection::Fov,
            SimpleDivision | Division => Projection::Division,
            OpenCvFisheye
            | SimpleRadialFisheye
            | RadialFisheye
            | ThinPrismFisheye
            | RadTanThinPrismFisheye
            | SimpleFisheye
            | Fisheye => Projection::Equidistant,
            Eucm => Projection::Eucm,
            Equirectangular => Projection::Equirectangular,
        }
    }

    /// How many focal-length parameters lead the list (COLMAP's `num_focal_params`); 0 for the panorama.
    fn num_focal_params(self) -> usize {
        use CameraModel::*;
        match self {
            SimplePinhole | SimpleRadial | Radial | SimpleRadialFisheye | RadialFisheye
            | SimpleDivision | SimpleFisheye => 1,
            Equirectangular => 0,
            _ => 2,
        }
    }
}

impl Camera {
    /// Checks what every other method assumes: the model's parameter count, finite parameters, a non-empty
    /// image. The message names the camera and what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        let expected = self.model.num_params();
        if self.params.len() != expected {
            return Err(format!(
                "camera {}: model {} takes {} parameters ({}), found {}",
                self.camera_id,
                self.model,
                expected,
                self.model.param_names().join(", "),
                self.params.len()
            ));
        }
        for (name, value) in self.model.param_names().iter().zip(&self.params) {
            if !value.is_finite() {
                return Err(format!(
                    "camera {}: parameter {} of model {} is {}, not a finite number",
                    self.camera_id, name, self.model, value
                ));
            }
        }
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "camera {}: image size {}x{} is empty, width and height must be > 0",
                self.camera_id, self.width, self.height
            ));
        }
        Ok(())
    }

    /// `[fx, fy]` in pixels (`[f, f]` for single-focal models); `None` for EQUIRECTANGULAR, which has no
    /// focal length, or when the parameter count is wrong.
    pub fn focal_lengths(&self) -> Option<[f64; 2]> {
        if !self.has_param_count() {
            return None;
        }
        match self.model.num_focal_params() {
            1 => Some([self.params[0], self.params[0]]),
            2 => Some([self.params[0], self.params[1]]),
            _ => None,
        }
    }

    /// `[cx, cy]` in pixels, COLMAP's convention (top-left pixel centre at (0.5, 0.5)); `None` for
    /// EQUIRECTANGULAR or when the parameter count is wrong.
    pub fn principal_point(&self) -> Option<[f64; 2]> {
        let nf = self.model.num_focal_params();
        if !self.has_param_count() || nf == 0 {
            return None;
        }
        Some([self.params[nf], self.params[nf + 1]])
    }

    /// Projects a point in camera coordinates to pixel coordinates, with the model's distortion exactly as
    /// COLMAP's `ImgFromCam` computes it, in COLMAP's pixel convention (centre of the top-left pixel at
    /// (0.5, 0.5): the model maths with `cx, cy` as stored).
    ///
    /// `None` when the model cannot image the point: at or behind the camera (`z < f64::EPSILON`, COLMAP's
    /// test) for every model but EQUIRECTANGULAR (which images any non-zero direction), outside the division
    /// or EUCM models' domain, a non-finite result, or a parameter list of the wrong length.
    pub fn project(&self, p_cam: [f64; 3]) -> Option<[f64; 2]> {
        if !self.has_param_count() {
            return None;
        }
        let pixel = if self.model == CameraModel::Equirectangular {
            equirectangular_pixel_from_ray(self.params[0], self.params[1], p_cam)?
        } else {
            let [x, y, z] = p_cam;
            // COLMAP rejects `w < epsilon`; the negated form also rejects NaN. The division model has no such
            // test in COLMAP, but a point behind a perspective camera is never imaged.
            if !at_least(z, f64::EPSILON) {
                return None;
            }
            let plane = [x / z, y / z];
            let extra = self.extra_params();
            let m = match self.model.projection() {
                Projection::Plane => add(plane, additive_distortion(self.model, extra, plane)),
                Projection::Equidistant => {
                    let e = equidistant_from_normal(plane);
                    add(e, additive_distortion(self.model, extra, e))
                }
                Projection::Fov => fov_distorted(extra[0], plane),
                Projection::Division => division_distorted(extra[0], plane)?,
                Projection::Eucm => eucm_distorted(extra[0], extra[1], plane)?,
                Projection::Equirectangular => return None,
            };
            let (f, c) = (self.focal_lengths()?, self.principal_point()?);
            [f[0] * m[0] + c[0], f[1] * m[1] + c[1]]
        };
        all_finite(&pixel).then_some(pixel)
    }

    /// The ray through a pixel, in camera coordinates: the inverse of [`Camera::project`].
    ///
    /// Every model with a focal length (the perspective, fisheye, FOV, division and EUCM models alike) returns
    /// the ray on the normalized plane, `(x, y, 1)`, as COLMAP's `CamFromImg` does: these models only image
    /// points with `z > 0`, so that form always exists. A fisheye pixel at or beyond 90 degrees off axis has
    /// no such form and gives `None`. EQUIRECTANGULAR returns the unit direction instead (COLMAP's
    /// `CamRayFromImg`), since its rays cover the whole sphere.
    ///
    /// Models whose distortion has no closed-form inverse (SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV, and
    /// the distorted fisheyes OPENCV_FISHEYE, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE, THIN_PRISM_FISHEYE,
    /// RAD_TAN_THIN_PRISM_FISHEYE; FOV for tiny omega) are undone by Newton's method as in COLMAP's
    /// `IterativeUndistortion`; `None` when it does not converge, or for a non-finite result.
    pub fn unproject(&self, pixel: [f64; 2]) -> Option<[f64; 3]> {
        if !self.has_param_count() {
            return None;
        }
        if self.model == CameraModel::Equirectangular {
            let ray = equirectangular_ray_from_pixel(self.params[0], self.params[1], pixel);
            return all_finite(&ray).then_some(ray);
        }
        let (f, c) = (self.focal_lengths()?, self.principal_point()?);
        let m = [(pixel[0] - c[0]) / f[0], (pixel[1] - c[1]) / f[1]];
        let extra = self.extra_params();
        let model = self.model;
        let plane = match model.projection() {
            Projection::Plane if extra.is_empty() => m,
            Projection::Plane => {
                undistorted_iteratively(|q| add(q, additive_distortion(model, extra, q)), m)?
            }
            Projection::Equidistant => {
                let e = if extra.is_empty() {
                    m
                } else {
                    undistorted_iteratively(|q| add(q, additive_distortion(model, extra, q)), m)?
                };
                normal_from_equidistant(e)?
            }
            Projection::Fov => fov_undistorted(extra[0], m)?,
            Projection::Division => division_undistorted(extra[0], m)?,
            Projection::Eucm => eucm_undistorted(extra[0], extra[1], m)?,
            Projection::Equirectangular => return None,
        };
        let ray = [plane[0], plane[1], 1.0];
        all_finite(&ray).then_some(ray)
    }

    fn has_param_count(&self) -> bool {
        self.params.len() == self.model.num_params()
    }

    /// The distortion parameters after focal lengths and principal point. Assumes the count was checked.
    fn extra_params(&self) -> &[f64] {
        let start = self.model.num_focal_params() + 2;
        self.params.get(start..).unwrap_or(&[])
    }
}

fn add(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] + b[0], a[1] + b[1]]
}

/// `value >= min`, false when `value` is NaN (so a NaN fails every domain test).
fn at_least(value: f64, min: f64) -> bool {
    value >= min
}

/// `value > min`, false when `value` is NaN.
fn above(value: f64, min: f64) -> bool {
    value > min
}

fn all_finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// The additive distortion `(du, dv)` of `q` (normalized plane, or equidistant plane for the fisheyes) for
/// the models COLMAP writes as `x + Distortion(x)`; zero for a model without distortion parameters.
/// `e` holds the model's extra parameters in COLMAP's order.
fn additive_distortion(model: CameraModel, e: &[f64], q: [f64; 2]) -> [f64; 2] {
    let [u, v] = q;
    let (u2, v2, uv) = (u * u, v * v, u * v);
    let r2 = u2 + v2;
    // Radial-tangential term shared by OPENCV, FULL_OPENCV and THIN_PRISM_FISHEYE.
    let tangential = |p1: f64, p2: f64| {
        [
            2.0 * p1 * uv + p2 * (r2 + 2.0 * u2),
            2.0 * p2 * uv + p1 * (r2 + 2.0 * v2),
        ]
    };
    match model {
        CameraModel::SimpleRadial | CameraModel::SimpleRadialFisheye => {
            let radial = e[0] * r2;
            [u * radial, v * radial]
        }
        CameraModel::Radial | CameraModel::RadialFisheye => {
            let radial = e[0] * r2 + e[1] * r2 * r2;
            [u * radial, v * radial]
        }
        CameraModel::OpenCv => {
            let radial = e[0] * r2 + e[1] * r2 * r2;
            let t = tangential(e[2], e[3]);
            [u * radial + t[0], v * radial + t[1]]
        }
        CameraModel::OpenCvFisheye => {
            let (r4, r6) = (r2 * r2, r2 * r2 * r2);
            let radial = e[0] * r2 + e[1] * r4 + e[2] * r6 + e[3] * r4 * r4;
            [u * radial, v * radial]
        }
        CameraModel::FullOpenCv => {
            let (r4, r6) = (r2 * r2, r2 * r2 * r2);
            // k1 k2 p1 p2 k3 k4 k5 k6: a rational radial factor, numerator k1 k2 k3, denominator k4 k5 k6.
            let radial = (1.0 + e[0] * r2 + e[1] * r4 + e[4] * r6)
                / (1.0 + e[5] * r2 + e[6] * r4 + e[7] * r6);
            let t = tangential(e[2], e[3]);
            [u * radial + t[0] - u, v * radial + t[1] - v]
        }
        CameraModel::ThinPrismFisheye => {
            let (r4, r6) = (r2 * r2, r2 * r2 * r2);
            // k1 k2 p1 p2 k3 k4 sx1 sy1.
            let radial = e[0] * r2 + e[1] * r4 + e[4] * r6 + e[5] * r4 * r4;
            let t = tangential(e[2], e[3]);
            [u * radial + t[0] + e[6] * r2, v * radial + t[1] + e[7] * r2]
        }
        CameraModel::RadTanThinPrismFisheye => {
            // k0..k5 radial in theta^2..theta^12, then tangential p0 p1 and thin prism s0..s3 applied to the
            // radially scaled point (Aria's Fisheye624), as COLMAP does.
            let mut scale = 1.0;
            let mut power = 1.0;
            for k in &e[..6] {
                power *= r2;
                scale += k * power;
            }
            let (x, y) = (scale * u, scale * v);
            let (x2, y2, xy) = (x * x, y * y, x * y);
            let s2 = x2 + y2;
            let s4 = s2 * s2;
            let (p0, p1) = (e[6], e[7]);
            let xd = x + 2.0 * p1 * xy + p0 * (s2 + 2.0 * x2) + e[8] * s2 + e[9] * s4;
            let yd = y + 2.0 * p0 * xy + p1 * (s2 + 2.0 * y2) + e[10] * s2 + e[11] * s4;
            [xd - u, yd - v]
        }
        _ => [0.0, 0.0],
    }
}

/// Normalized plane → equidistant plane: the same direction, length `theta = atan(r)` (COLMAP's
/// `FisheyeFromNormal`, which leaves points within machine epsilon of the axis as they are).
fn equidistant_from_normal(q: [f64; 2]) -> [f64; 2] {
    let r = q[0].hypot(q[1]);
    if r > f64::EPSILON {
        let s = r.atan() / r;
        [q[0] * s, q[1] * s]
    } else {
        q
    }
}

/// Equidistant plane → normalized plane: length `tan(theta)`. `None` at or beyond 90 degrees off axis, where
/// the ray has no point on the plane `z = 1` (COLMAP's `NormalFromFisheye` would pass such points through
/// unscaled).
fn normal_from_equidistant(e: [f64; 2]) -> Option<[f64; 2]> {
    let theta = e[0].hypot(e[1]);
    if theta <= f64::EPSILON {
        return Some(e);
    }
    if theta >= std::f64::consts::FRAC_PI_2 {
        return None;
    }
    let s = theta.tan() / theta;
    Some([e[0] * s, e[1] * s])
}

/// Below this `omega^2` or `r^2` COLMAP's FOV model switches to a second-order series (its `kEpsilon`).
const FOV_SERIES_EPSILON: f64 = 1e-4;

/// FOV distortion exactly as COLMAP's `FOVCameraModel::Distortion`: the radius becomes
/// `atan(2 r tan(omega/2)) / omega`, with COLMAP's series for small `omega` or `r`.
///
/// COLMAP's small-`omega` series, `1 + omega^2 r^2 / 3 - omega^2 / 12`, is the series of the *inverse*
/// factor (expanding `atan(2 r tan(omega/2)) / (r omega)` gives `1 - omega^2 r^2 / 3 + omega^2 / 12`). It is
/// kept as is: bundle adjustment fitted the parameters through this very projection.
fn fov_distorted(omega: f64, q: [f64; 2]) -> [f64; 2] {
    let r2 = q[0] * q[0] + q[1] * q[1];
    let omega2 = omega * omega;
    let factor = if omega2 < FOV_SERIES_EPSILON {
        omega2 * r2 / 3.0 - omega2 / 12.0 + 1.0
    } else if r2 < FOV_SERIES_EPSILON {
        let t = (omega / 2.0).tan();
        -2.0 * t * (4.0 * r2 * t * t - 3.0) / (3.0 * omega)
    } else {
        let r = r2.sqrt();
        (r * 2.0 * (omega / 2.0).tan()).atan() / (r * omega)
    };
    [q[0] * factor, q[1] * factor]
}

/// Inverse of [`fov_distorted`]: COLMAP's closed-form `Undistortion` (radius `tan(rd omega) / (2 tan(omega/2))`,
/// with its small-radius series). For `omega^2` under COLMAP's threshold that closed form is not the inverse
/// of COLMAP's projection (see [`fov_distorted`]), so the projection is inverted by Newton's method instead.
/// `None` where `rd omega` reaches 90 degrees (the ray would leave the front half-space).
fn fov_undistorted(omega: f64, m: [f64; 2]) -> Option<[f64; 2]> {
    let r2 = m[0] * m[0] + m[1] * m[1];
    let omega2 = omega * omega;
    if omega2 < FOV_SERIES_EPSILON {
        return undistorted_iteratively(|q| fov_distorted(omega, q), m);
    }
    let factor = if r2 < FOV_SERIES_EPSILON {
        omega * (omega2 * r2 + 3.0) / (6.0 * (omega / 2.0).tan())
    } else {
        let r = r2.sqrt();
        if (r * omega).abs() >= std::f64::consts::FRAC_PI_2 {
            return None;
        }
        (r * omega).tan() / (r * 2.0 * (omega / 2.0).tan())
    };
    Some([m[0] * factor, m[1] * factor])
}

/// Division model projection (COLMAP's `SimpleDivision`/`Division` `ImgFromCam`, evaluated at `w = 1`, to
/// which it is invariant for `w > 0`): the ray `(q, 1)` meets the image at `s q` with `s` the smaller root of
/// `k |q|^2 s^2 - s + 1 = 0`, i.e. `s = 2 / (1 + sqrt(1 - 4 k |q|^2))`. `None` without a real root.
fn division_distorted(k: f64, q: [f64; 2]) -> Option<[f64; 2]> {
    let rho2 = q[0] * q[0] + q[1] * q[1];
    let disc2 = 1.0 - 4.0 * rho2 * k;
    if disc2 < 0.0 {
        return None;
    }
    let s = 2.0 / (1.0 + disc2.sqrt());
    Some([s * q[0], s * q[1]])
}

/// Division model unprojection in closed form: the ray is `(m, 1 + k |m|^2)`. `None` when that last
/// component is not positive (the ray would not point forward).
fn division_undistorted(k: f64, m: [f64; 2]) -> Option<[f64; 2]> {
    let denom = 1.0 + k * (m[0] * m[0] + m[1] * m[1]);
    if !above(denom, f64::EPSILON) {
        return None;
    }
    Some([m[0] / denom, m[1] / denom])
}

/// EUCM projection as COLMAP's `EUCMCameraModel::ImgFromCam`, at `w = 1`: `q / (alpha rho + 1 - alpha)`,
/// `rho = sqrt(beta |q|^2 + 1)`. `None` when the denominator is not positive.
fn eucm_distorted(alpha: f64, beta: f64, q: [f64; 2]) -> Option<[f64; 2]> {
    let rho2 = beta * (q[0] * q[0] + q[1] * q[1]) + 1.0;
    if rho2 < 0.0 {
        return None;
    }
    let den = alpha * rho2.sqrt() + (1.0 - alpha);
    if !at_least(den, f64::EPSILON) {
        return None;
    }
    Some([q[0] / den, q[1] / den])
}

/// EUCM unprojection in closed form, COLMAP's `CamFromImg`: the ray's depth on the unit-focal plane is
/// `(1 - alpha^2 beta r^2) / (alpha sqrt(1 - (2 alpha - 1) beta r^2) + 1 - alpha)`. `None` outside the
/// model's image disc or for a ray that does not point forward.
fn eucm_undistorted(alpha: f64, beta: f64, m: [f64; 2]) -> Option<[f64; 2]> {
    let r2 = m[0] * m[0] + m[1] * m[1];
    let gamma = 1.0 - alpha;
    let radicand = 1.0 - (alpha - gamma) * beta * r2;
    if radicand < 0.0 {
        return None;
    }
    let helper_den = alpha * radicand.sqrt() + gamma;
    if !at_least(helper_den, f64::EPSILON) {
        return None;
    }
    let depth = (1.0 - alpha * alpha * beta * r2) / helper_den;
    if !at_least(depth, f64::EPSILON) {
        return None;
    }
    Some([m[0] / depth, m[1] / depth])
}

/// Equirectangular projection as COLMAP's: azimuth `atan2(x, z)` from the forward axis across the width,
/// elevation `atan2(-y, hypot(x, z))` (up is `-y`) down the height. `w, h` are the model's parameters.
fn equirectangular_pixel_from_ray(w: f64, h: f64, p: [f64; 3]) -> Option<[f64; 2]> {
    let [x, y, z] = p;
    let horizontal = x.hypot(z);
    if !at_least(horizontal + y.abs(), f64::EPSILON) {
        return None;
    }
    let azimuth = x.atan2(z);
    let elevation = (-y).atan2(horizontal);
    Some([
        (azimuth / std::f64::consts::TAU + 0.5) * w,
        (0.5 - elevation / std::f64::consts::PI) * h,
    ])
}

/// The unit direction of an equirectangular pixel (COLMAP's `CamRayFromImg`).
fn equirectangular_ray_from_pixel(w: f64, h: f64, pixel: [f64; 2]) -> [f64; 3] {
    let azimuth = std::f64::consts::TAU * (pixel[0] / w - 0.5);
    let elevation = std::f64::consts::PI * (0.5 - pixel[1] / h);
    let (sin_az, cos_az) = azimuth.sin_cos();
    let (sin_el, cos_el) = elevation.sin_cos();
    [cos_el * sin_az, -sin_el, cos_el * cos_az]
}

/// Solves `distorted(x) = target` for `x` by Newton's method from `x = target`, the idea of COLMAP's
/// `IterativeUndistortion`: at most 100 iterations (COLMAP's count), a central-difference Jacobian with
/// relative step 1e-6 (COLMAP's older numeric variant), and COLMAP's trust region (a step is cut to
/// `max(0.1 |x|, 0.1)`). Converged when the residual or the step falls below ~1e-14 relative, far tighter
/// than COLMAP's 1e-5 step, so a round trip holds to 1e-9 px; `None` when it does not converge or the
/// Jacobian is singular.
fn undistorted_iteratively(
    distorted: impl Fn([f64; 2]) -> [f64; 2],
    target: [f64; 2],
) -> Option<[f64; 2]> {
    const MAX_ITERATIONS: usize = 100;
    const REL_DIFF_STEP: f64 = 1e-6;
    const TOLERANCE: f64 = 1e-14;
    const STEP_RADIUS: f64 = 0.1;
    let scale = 1.0 + target[0].hypot(target[1]);
    let mut x = target;
    for _ in 0..MAX_ITERATIONS {
        let d = distorted(x);
        let residual = [d[0] - target[0], d[1] - target[1]];
        if !all_finite(&residual) {
            return None;
        }
        if residual[0].hypot(residual[1]) <= TOLERANCE * scale {
            return Some(x);
        }
        // Jacobian columns by central differences.
        let mut jac = [[0.0; 2]; 2];
        for j in 0..2 {
            let h = REL_DIFF_STEP * x[j].abs().max(1.0);
            let (mut plus, mut minus) = (x, x);
            plus[j] += h;
            minus[j] -= h;
            let (dp, dm) = (distorted(plus), distorted(minus));
            jac[0][j] = (dp[0] - dm[0]) / (2.0 * h);
            jac[1][j] = (dp[1] - dm[1]) / (2.0 * h);
        }
        let det = jac[0][0] * jac[1][1] - jac[0][1] * jac[1][0];
        if !det.is_finite() || det.abs() < 1e-300 {
            return None;
        }
        let mut step = [
            (jac[1][1] * residual[0] - jac[0][1] * residual[1]) / det,
            (jac[0][0] * residual[1] - jac[1][0] * residual[0]) / det,
        ];
        let radius = (STEP_RADIUS * x[0].hypot(x[1])).max(STEP_RADIUS);
        let norm = step[0].hypot(step[1]);
        if !norm.is_finite() {
            return None;
        }
        if norm > radius {
            step = [step[0] * radius / norm, step[1] * radius / norm];
        }
        x = [x[0] - step[0], x[1] - step[1]];
        if norm <= TOLERANCE * scale {
            return Some(x);
        }
    }
    None
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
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

    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_4, PI};

    fn cam(model: CameraModel, params: &[f64]) -> Camera {
        Camera {
            camera_id: 1,
            model,
            width: 1000,
            height: 800,
            params: params.to_vec(),
        }
    }

    fn assert_close(a: [f64; 2], b: [f64; 2], tol: f64) {
        assert!(
            (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol,
            "{a:?} != {b:?}"
        );
    }

    #[test]
    fn simple_pinhole_and_pinhole_values() {
        let c = cam(CameraModel::SimplePinhole, &[100.0, 50.0, 40.0]);
        assert_close(c.project([1.0, 2.0, 4.0]).unwrap(), [75.0, 90.0], 1e-12);
        let c = cam(CameraModel::Pinhole, &[100.0, 200.0, 50.0, 40.0]);
        assert_close(c.project([1.0, 2.0, 4.0]).unwrap(), [75.0, 140.0], 1e-12);
        assert_eq!(c.unproject([75.0, 140.0]).unwrap(), [0.25, 0.5, 1.0]);
    }

    #[test]
    fn simple_radial_value() {
        // u = f x (1 + k r^2) + cx with x = 0.2, y = 0.4, r^2 = 0.2, k = 0.1: factor 1.02.
        let c = cam(CameraModel::SimpleRadial, &[100.0, 50.0, 40.0, 0.1]);
        assert_close(c.project([0.4, 0.8, 2.0]).unwrap(), [70.4, 80.8], 1e-12);
        let ray = c.unproject([70.4, 80.8]).unwrap();
        assert_close([ray[0], ray[1]], [0.2, 0.4], 1e-12);
        assert_eq!(ray[2], 1.0);
    }

    #[test]
    fn opencv_value() {
        // x = 0.2, y = 0.4, r^2 = 0.2, radial = k1 r^2 + k2 r^4 = 0.0204;
        // du = 0.2*0.0204 + 2 p1 xy + p2 (r^2 + 2x^2) = 0.00408 + 0.00016 + 0.00056 = 0.0048,
        // dv = 0.4*0.0204 + 2 p2 xy + p1 (r^2 + 2y^2) = 0.00816 + 0.00032 + 0.00052 = 0.009.
        let c = cam(
            CameraModel::OpenCv,
            &[100.0, 110.0, 50.0, 40.0, 0.1, 0.01, 0.001, 0.002],
        );
        assert_close(c.project([0.2, 0.4, 1.0]).unwrap(), [70.48, 84.99], 1e-12);
    }

    #[test]
    fn fisheye_values() {
        // 45 degrees off axis: equidistant radius theta = pi/4.
        let c = cam(CameraModel::SimpleFisheye, &[100.0, 50.0, 40.0]);
        assert_close(
            c.project([1.0, 0.0, 1.0]).unwrap(),
            [50.0 + 100.0 * FRAC_PI_4, 40.0],
            1e-12,
        );
        let c = cam(CameraModel::Fisheye, &[100.0, 120.0, 50.0, 40.0]);
        assert_close(
            c.project([0.0, 3.0, 3.0]).unwrap(),
            [50.0, 40.0 + 120.0 * FRAC_PI_4],
            1e-12,
        );
        // OPENCV_FISHEYE: theta (1 + k1 theta^2).
        let c = cam(
            CameraModel::OpenCvFisheye,
            &[100.0, 100.0, 50.0, 40.0, 0.1, 0.0, 0.0, 0.0],
        );
        let t = FRAC_PI_4;
        assert_close(
            c.project([1.0, 0.0, 1.0]).unwrap(),
            [50.0 + 100.0 * t * (1.0 + 0.1 * t * t), 40.0],
            1e-12,
        );
        // A pixel 2 rad off axis has no point on the plane z = 1.
        let c = cam(CameraModel::SimpleFisheye, &[100.0, 0.0, 0.0]);
        assert_eq!(c.unproject([200.0, 0.0]), None);
    }

    #[test]
    fn division_eucm_fov_values() {
        // Division: s = 2 / (1 + sqrt(1 - 4 k rho^2)), rho = 0.5, k = 0.1.
        let c = cam(CameraModel::SimpleDivision, &[100.0, 50.0, 40.0, 0.1]);
        let s = 2.0 / (1.0 + 0.9f64.sqrt());
        assert_close(
            c.project([0.5, 0.0, 1.0]).unwrap(),
            [50.0 + 100.0 * s * 0.5, 40.0],
            1e-12,
        );
        // No real root: 1 - 4 k rho^2 < 0.
        assert_eq!(c.project([2.0, 0.0, 1.0]), None);
        // EUCM, alpha = 0.5, beta = 1, point (1, 0, 1): x / (alpha sqrt(beta x^2 + z^2) + (1 - alpha) z).
        let c = cam(CameraModel::Eucm, &[100.0, 100.0, 50.0, 40.0, 0.5, 1.0]);
        let den = 0.5 * 2f64.sqrt() + 0.5;
        assert_close(
            c.project([1.0, 0.0, 1.0]).unwrap(),
            [50.0 + 100.0 / den, 40.0],
            1e-12,
        );
        // EUCM with alpha = 0 is a pinhole.
        let c = cam(CameraModel::Eucm, &[100.0, 100.0, 50.0, 40.0, 0.0, 1.0]);
        assert_close(c.project([0.3, 0.2, 1.0]).unwrap(), [80.0, 60.0], 1e-12);
        // FOV: radius atan(2 r tan(omega / 2)) / omega.
        let c = cam(CameraModel::Fov, &[100.0, 100.0, 50.0, 40.0, 0.5]);
        let rd = (2.0 * 0.2 * 0.25f64.tan()).atan() / 0.5;
        assert_close(
            c.project([0.2, 0.0, 1.0]).unwrap(),
            [50.0 + 100.0 * rd, 40.0],
            1e-12,
        );
        // COLMAP's series for omega^2 < 1e-4: factor 1 + omega^2 r^2 / 3 - omega^2 / 12 (r = 1 here).
        let w: f64 = 0.005;
        let c = cam(CameraModel::Fov, &[100.0, 100.0, 0.0, 0.0, w]);
        let f = 1.0 + w * w / 3.0 - w * w / 12.0;
        assert_close(
            c.project([0.6, 0.8, 1.0]).unwrap(),
            [60.0 * f, 80.0 * f],
            1e-12,
        );
    }

    #[test]
    fn equirectangular_values() {
        let c = cam(CameraModel::Equirectangular, &[400.0, 200.0]);
        assert_close(c.project([0.0, 0.0, 1.0]).unwrap(), [200.0, 100.0], 1e-12);
        assert_close(c.project([1.0, 0.0, 0.0]).unwrap(), [300.0, 100.0], 1e-12);
        assert_close(c.project([0.0, -1.0, 0.0]).unwrap(), [200.0, 0.0], 1e-12);
        // Behind the camera is fine on a sphere.
        assert_close(c.project([-1.0, 0.0, -1.0]).unwrap(), [50.0, 100.0], 1e-12);
        assert_eq!(c.project([0.0, 0.0, 0.0]), None);
        let ray = c.unproject([300.0, 100.0]).unwrap();
        assert!((ray[0] - 1.0).abs() < 1e-12 && ray[1].abs() < 1e-12 && ray[2].abs() < 1e-12);
    }

    #[test]
    fn behind_camera_and_bad_input_give_none() {
        for m in CameraModel::all().filter(|m| *m != CameraModel::Equirectangular) {
            let mut params = vec![0.0; m.num_params()];
            params[0] = 100.0;
            if m.num_focal_params() == 2 {
                params[1] = 100.0;
            }
            if m == CameraModel::Eucm {
                params[5] = 1.0;
            }
            let c = cam(m, &params);
            assert!(c.project([0.1, 0.1, 1.0]).is_some(), "{m}");
            assert_eq!(c.project([0.1, 0.1, -1.0]), None, "{m}");
            assert_eq!(c.project([0.1, 0.1, 0.0]), None, "{m}");
            assert_eq!(c.project([f64::NAN, 0.1, 1.0]), None, "{m}");
            assert_eq!(c.unproject([f64::INFINITY, 0.0]), None, "{m}");
            let short = cam(m, &params[..params.len() - 1]);
            assert_eq!(short.project([0.1, 0.1, 1.0]), None, "{m}");
            assert_eq!(short.unproject([1.0, 1.0]), None, "{m}");
            let mut zero_focal = params.clone();
            zero_focal[0] = 0.0;
            assert_eq!(cam(m, &zero_focal).unproject([1.0, 1.0]), None, "{m}");
        }
    }

    #[test]
    fn validate_names_the_problem() {
        assert!(cam(CameraModel::OpenCv, &[1.0; 8]).validate().is_ok());
        let e = cam(CameraModel::OpenCv, &[1.0; 7]).validate().unwrap_err();
        assert!(
            e.contains("OPENCV") && e.contains('8') && e.contains('7'),
            "{e}"
        );
        let e = cam(CameraModel::SimpleRadial, &[1.0, 2.0, 3.0, f64::NAN])
            .validate()
            .unwrap_err();
        assert!(e.contains("parameter k") && e.contains("NaN"), "{e}");
        let mut c = cam(CameraModel::Pinhole, &[1.0; 4]);
        c.width = 0;
        assert!(c.validate().unwrap_err().contains("0x800"));
        c.width = 10;
        c.height = 0;
        assert!(c.validate().is_err());
    }

    #[test]
    fn focal_lengths_and_principal_point() {
        let c = cam(CameraModel::SimpleRadial, &[100.0, 50.0, 40.0, 0.1]);
        assert_eq!(c.focal_lengths(), Some([100.0, 100.0]));
        assert_eq!(c.principal_point(), Some([50.0, 40.0]));
        let c = cam(CameraModel::Eucm, &[100.0, 110.0, 50.0, 40.0, 0.5, 1.0]);
        assert_eq!(c.focal_lengths(), Some([100.0, 110.0]));
        assert_eq!(c.principal_point(), Some([50.0, 40.0]));
        assert_eq!(
            cam(CameraModel::Equirectangular, &[4.0, 2.0]).focal_lengths(),
            None
        );
    }

    /// Plausible parameters: focal lengths 200-2000 px, principal point inside a 1000x800 image, small
    /// distortions (so that the distortion stays monotonic over the field of view the points span).
    fn params_strategy(model: CameraModel) -> BoxedStrategy<Vec<f64>> {
        use CameraModel::*;
        let extra: Vec<std::ops::Range<f64>> = match model {
            SimplePinhole | Pinhole | SimpleFisheye | Fisheye | Equirectangular => vec![],
            SimpleRadial => vec![-0.2..0.2],
            Radial | RadialFisheye => vec![-0.1..0.1, -0.02..0.02],
            SimpleRadialFisheye => vec![-0.05..0.05],
            OpenCv => vec![-0.1..0.1, -0.02..0.02, -0.002..0.002, -0.002..0.002],
            OpenCvFisheye => vec![-0.05..0.05, -0.01..0.01, -0.002..0.002, -0.002..0.002],
            FullOpenCv => vec![
                -0.1..0.1,
                -0.02..0.02,
                -0.002..0.002,
                -0.002..0.002,
                -0.01..0.01,
                -0.05..0.05,
                -0.01..0.01,
                -0.005..0.005,
            ],
            ThinPrismFisheye => vec![
                -0.05..0.05,
                -0.01..0.01,
                -0.001..0.001,
                -0.001..0.001,
                -0.002..0.002,
                -0.001..0.001,
                -0.001..0.001,
                -0.001..0.001,
            ],
            RadTanThinPrismFisheye => {
                let mut v = vec![-0.05..0.05, -0.01..0.01];
                v.extend(std::iter::repeat_n(-0.001..0.001, 10));
                v
            }
            SimpleDivision | Division => vec![-0.2..0.2],
            Fov => vec![0.2..1.2],
            Eucm => vec![0.0..1.0, 0.5..2.0],
        };
        if model == Equirectangular {
            return (100.0..8000.0f64, 50.0..4000.0f64)
                .prop_map(|(w, h)| vec![w, h])
                .boxed();
        }
        let nf = model.num_focal_params();
        let fov_tiny = model == Fov;
        (
            200.0..2000.0f64,
            0.95..1.05f64,
            100.0..1000.0f64,
            100.0..800.0f64,
            extra,
            0.0..0.0099f64,
            any::<bool>(),
        )
            .prop_map(move |(f, aspect, cx, cy, extra, tiny, use_tiny)| {
                let mut p = vec![f];
                if nf == 2 {
                    p.push(f * aspect);
                }
                p.extend([cx, cy]);
                p.extend(extra);
                // Half the FOV cases take omega below COLMAP's series threshold (omega^2 < 1e-4).
                if fov_tiny && use_tiny {
                    p[4] = tiny;
                }
                p
            })
            .boxed()
    }

    /// A point in front of the camera within the model's field of view: up to about 31 degrees off axis
    /// (normalized coordinates within 0.6) for the perspective models, up to 75 degrees for the fisheye and
    /// EUCM models, the whole sphere but the poles and the seam for the panorama; depth 0.1-100.
    fn point_strategy(model: CameraModel) -> BoxedStrategy<[f64; 3]> {
        let depth = 0.1..100.0f64;
        match model.projection() {
            Projection::Plane | Projection::Division => (-0.6..0.6f64, -0.6..0.6f64, depth)
                .prop_map(|(a, b, z)| [a * z, b * z, z])
                .boxed(),
            Projection::Fov => (-1.0..1.0f64, -1.0..1.0f64, depth)
                .prop_map(|(a, b, z)| [a * z, b * z, z])
                .boxed(),
            Projection::Equidistant | Projection::Eucm => (0.0..1.3f64, -PI..PI, depth)
                .prop_map(|(t, az, d)| {
                    [d * t.sin() * az.cos(), d * t.sin() * az.sin(), d * t.cos()]
                })
                .boxed(),
            Projection::Equirectangular => (-3.1..3.1f64, -1.55..1.55f64, depth)
                .prop_map(|(az, el, d)| {
                    [
                        d * el.cos() * az.sin(),
                        -d * el.sin(),
                        d * el.cos() * az.cos(),
                    ]
                })
                .boxed(),
        }
    }

    fn angle_between(a: [f64; 3], b: [f64; 3]) -> f64 {
        let cross = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        (cross[0].hypot(cross[1]).hypot(cross[2])).atan2(dot)
    }

    fn round_trip(model: CameraModel, params: Vec<f64>, p: [f64; 3]) -> Result<(), TestCaseError> {
        let c = Camera {
            camera_id: 7,
            model,
            width: 1000,
            height: 800,
            params,
        };
        prop_assert!(c.validate().is_ok());
        let pixel = c
            .project(p)
            .ok_or_else(|| TestCaseError::fail("project failed"))?;
        let ray = c
            .unproject(pixel)
            .ok_or_else(|| TestCaseError::fail(format!("unproject {pixel:?} failed")))?;
        if model == CameraModel::Equirectangular {
            prop_assert!((ray[0].hypot(ray[1]).hypot(ray[2]) - 1.0).abs() < 1e-12);
        } else {
            prop_assert_eq!(ray[2], 1.0);
        }
        let angle = angle_between(ray, p);
        prop_assert!(
            angle < 1e-9,
            "angle {} rad between {:?} and {:?}",
            angle,
            ray,
            p
        );
        let again = c
            .project(ray)
            .ok_or_else(|| TestCaseError::fail("reprojection failed"))?;
        let err = (again[0] - pixel[0]).hypot(again[1] - pixel[1]);
        prop_assert!(err < 1e-6, "reprojection error {} px", err);
        Ok(())
    }

    macro_rules! round_trip_tests {
        ($($name:ident: $model:expr,)*) => {
            proptest! {
                #![proptest_config(ProptestConfig::with_cases(64))]
                $(
                    #[test]
                    fn $name((params, p) in (params_strategy($model), point_strategy($model))) {
                        round_trip($model, params, p)?;
                    }
                )*
            }
        };
    }

    round_trip_tests! {
        round_trip_simple_pinhole: CameraModel::SimplePinhole,
        round_trip_pinhole: CameraModel::Pinhole,
        round_trip_simple_radial: CameraModel::SimpleRadial,
        round_trip_radial: CameraModel::Radial,
        round_trip_opencv: CameraModel::OpenCv,
        round_trip_opencv_fisheye: CameraModel::OpenCvFisheye,
        round_trip_full_opencv: CameraModel::FullOpenCv,
        round_trip_fov: CameraModel::Fov,
        round_trip_simple_radial_fisheye: CameraModel::SimpleRadialFisheye,
        round_trip_radial_fisheye: CameraModel::RadialFisheye,
        round_trip_thin_prism_fisheye: CameraModel::ThinPrismFisheye,
        round_trip_rad_tan_thin_prism_fisheye: CameraModel::RadTanThinPrismFisheye,
        round_trip_simple_division: CameraModel::SimpleDivision,
        round_trip_division: CameraModel::Division,
        round_trip_simple_fisheye: CameraModel::SimpleFisheye,
        round_trip_fisheye: CameraModel::Fisheye,
        round_trip_eucm: CameraModel::Eucm,
        round_trip_equirectangular: CameraModel::Equirectangular,
    }
}
