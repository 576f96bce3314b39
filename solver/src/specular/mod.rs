//! The specular cues of the robust variant and their fusion, one file a cue.
//!
//! - [`crate::specular::evidence`]: what makes a pixel darker at all: per-view gains, a misregistration-tolerant excess along
//!   the light's colour, a noise threshold; the per-pixel confidence.
//! - [`crate::specular::ratio`]: the single-image intensity ratio (Shen 2013) under the multi-view light colour, which sees the
//!   sheen every view shares.
//! - [`crate::specular::sheen`]: the common sheen, a lobe about the dominant light fitted per region to the two cues
//!   above, which carries a broad lobe into the views where every view holds part of it.
//! - [`crate::specular::envelope`]: the tolerant envelope, the cross-view comparison at the scale the mesh supports,
//!   which vetoes the evidence where another view holds as much near the same surface point.
//! - [`crate::specular::smoothing`]: the removed specular smoothed where it is weak.
//! - [`crate::specular::fusion`]: the removed specular of a view from the cross-view `g` of [`crate::robust`] and the two above.

pub mod envelope;
pub mod evidence;
pub mod fusion;
pub mod ratio;
pub mod sheen;
pub mod smoothing;
