//! `hlr eval`: the paper's Section 5 scores of predicted highlight-free images against ground truth.
//!
//! Scores are computed on the images as stored (8-bit or 16-bit code values scaled to [0, 1], the display
//! encoding the paper's figures and tables use), per view inside the bounding box of the view's mask: RMSE×100 and
//! SSIM; across views mean, median, SD and RSD (Table 2); and where ground-truth specular images exist, the
//! specular-leak figure (how much highlight is left where the truth has the strongest highlights).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use colmap_io::{read_image, Encoding, ImageInfo, RgbImage};
use hlr_solver::metrics::{specular_leak, summary_from_values, view_metrics, Summary};
use rayon::prelude::*;
use serde::Serialize;

use crate::cli::EvalArgs;

/// Pixels of the views scored at once (see [`evaluate`]).
const EVAL_BATCH_PIXELS: usize = 16_000_000;

/// The pixel count of the image at `path` from its header (0 when it cannot be read: the scoring says why).
fn image_pixels(path: &Path) -> usize {
    colmap_io::image_dimensions(path)
        .map(|(w, h)| w as usize * h as usize)
        .unwrap_or(0)
}

/// Scores of one view.
#[derive(Debug, Clone, Serialize)]
pub struct ViewScore {
    /// The image's name (relative path).
    pub name: String,
    /// RMSE×100 on [0, 1] values inside the mask's bounding box.
    pub rmse_x100: f64,
    /// SSIM inside the mask's bounding box.
    pub ssim: f64,
    /// Mean excess over the GT diffuse in the 5% strongest GT-specular pixels (×100), where GT specular exists.
    pub specular_leak_x100: Option<f64>,
}

/// Scores of a set of views.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Per view, in name order.
    pub views: Vec<ViewScore>,
    /// RMSE×100 across views.
    pub rmse_x100: Summary,
    /// SSIM across views.
    pub ssim: Summary,
    /// Specular leak ×100 across views, where GT specular exists.
    pub specular_leak_x100: Option<Summary>,
}

/// The folders `hlr eval` compares: predictions, GT diffuse, and optional masks and GT specular.
#[derive(Debug, Clone)]
pub struct EvalDirs {
    /// Predicted images.
    pub pred: PathBuf,
    /// Ground-truth diffuse images.
    pub diffuse: PathBuf,
    /// Masks, where given or found.
    pub mask: Option<PathBuf>,
    /// Ground-truth specular images, where found.
    pub specular: Option<PathBuf>,
}

/// Resolves `--pred`, `--gt`, `--mask` the way users pass them: an `hlr run` output or a workspace means its
/// `images/` (or `dense/images`); a `ground_truth/` folder means its `diffuse/`, `mask/` and `specular/`.
pub fn eval_dirs_from_args(pred: &Path, gt: &Path, mask: Option<&Path>) -> EvalDirs {
    let pred = ["images", "dense/images"]
        .iter()
        .map(|s| pred.join(s))
        .find(|p| p.is_dir())
        .unwrap_or_else(|| pred.to_path_buf());
    let gt_root = if gt.join("ground_truth/diffuse").is_dir() {
        gt.join("ground_truth")
    } else {
        gt.to_path_buf()
    };
    let (diffuse, default_mask, specular) = if gt_root.join("diffuse").is_dir() {
        (
            gt_root.join("diffuse"),
            Some(gt_root.join("mask")),
            Some(gt_root.join("specular")),
        )
    } else {
        (gt_root.clone(), None, None)
    };
    EvalDirs {
        pred,
        diffuse,
        mask: mask
            .map(Path::to_path_buf)
            .or(default_mask.filter(|p| p.is_dir())),
        specular: specular.filter(|p| p.is_dir()),
    }
}

/// Runs `hlr eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    let dirs = eval_dirs_from_args(&args.pred, &args.gt, args.mask.as_deref());
    let report = evaluate(&dirs)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table_from_report(&report, &dirs));
    }
    Ok(())
}

/// Image files under `dir` (recursively), as names relative to it, sorted.
fn image_names_in(dir: &Path) -> Result<Vec<String>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
        for e in std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot list the folder", dir.display()))?
        {
            let p = e
                .with_context(|| format!("{}: cannot list the folder", dir.display()))?
                .path();
            if p.is_dir() {
                walk(root, &p, out)?;
            } else if colmap_io::FileFormat::from_extension(&p).is_some() {
                if let Ok(rel) = p.strip_prefix(root) {
                    out.push(rel.to_string_lossy().into_owned());
                }
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out)?;
    out.sort();
    Ok(out)
}

/// Reads an image as stored: code values over full scale, no transfer curve (EXR as is).
fn stored_values(path: &Path) -> Result<RgbImage> {
    Ok(stored_image(path)?.0)
}

/// An image as stored (as [`stored_values`]), with what its file said of it.
fn stored_image(path: &Path) -> Result<(RgbImage, ImageInfo)> {
    Ok(read_image(path, Encoding::Linear)?)
}

/// One view's prediction and ground-truth diffuse as stored, handed to the hook of [`evaluate_with`] once
/// the view is scored (so that a caller that also pictures them need not decode them again).
pub struct ScoredImages {
    /// The predicted image and its file's description.
    pub pred: (RgbImage, ImageInfo),
    /// The ground-truth diffuse image and its file's description.
    pub gt: (RgbImage, ImageInfo),
}

/// A mask file as a flag per pixel: set where its channels (code values over full scale) sum above 1.5,
/// with its size. Read as stored codes: a 24-Mpixel mask expanded to float RGB would be 288 MB for 24 MB
/// of flags.
fn mask_from_file(path: &Path) -> Result<(Vec<bool>, (u32, u32))> {
    let (stored, _) = colmap_io::read_image_stored(path, Encoding::Linear)?;
    let pixels = stored.width as usize * stored.height as usize;
    let flags = (0..pixels)
        .into_par_iter()
        .map(|p| {
            let c = stored.rgb(p);
            c[0] + c[1] + c[2] > 1.5
        })
        .collect();
    Ok((flags, (stored.width, stored.height)))
}

fn same_size(a: &RgbImage, b: &RgbImage, a_path: &Path, b_path: &Path) -> Result<()> {
    same_dimensions((a.width, a.height), b, a_path, b_path)
}

fn same_dimensions(a: (u32, u32), b: &RgbImage, a_path: &Path, b_path: &Path) -> Result<()> {
    if a != (b.width, b.height) {
        bail!(
            "{} is {}x{} but {} is {}x{}",
            a_path.display(),
            a.0,
            a.1,
            b_path.display(),
            b.width,
            b.height
        );
    }
    Ok(())
}

/// The scores of view `name` (its ground truth, prediction and, where given, mask and true specular).
///
/// The view's files are decoded side by side: decoding is one thread per file, and at 24 megapixels the
/// decoding, not the scoring, is most of the time.
fn view_score(
    dirs: &EvalDirs,
    name: &str,
    on_view: &(dyn Fn(&str, ScoredImages) + Sync),
) -> Result<ViewScore> {
    let gt_path = dirs.diffuse.join(name);
    let pred_path = dirs.pred.join(name);
    if !pred_path.is_file() {
        bail!(
            "{}: prediction missing for ground-truth view {name}",
            pred_path.display()
        );
    }
    let mask_path = dirs.mask.as_ref().map(|d| d.join(name));
    let spec_path = dirs
        .specular
        .as_ref()
        .map(|d| d.join(name))
        .filter(|p| p.is_file());
    let read_optional = |p: &Option<PathBuf>| p.as_deref().map(stored_values).transpose();
    let t0 = std::time::Instant::now();
    let ((gt, pred), (mask, spec)) = rayon::join(
        || rayon::join(|| stored_image(&gt_path), || stored_image(&pred_path)),
        || {
            rayon::join(
                || mask_path.as_deref().map(mask_from_file).transpose(),
                || read_optional(&spec_path),
            )
        },
    );
    let ((gt, gt_info), (pred, pred_info), mask, spec) = (gt?, pred?, mask?, spec?);
    same_size(&pred, &gt, &pred_path, &gt_path)?;
    let (w, h) = (gt.width as usize, gt.height as usize);
    let mask = match (mask, &mask_path) {
        (Some((flags, dims)), Some(p)) => {
            same_dimensions(dims, &gt, p, &gt_path)?;
            Some(flags)
        }
        _ => None,
    };
    if let (Some(s), Some(p)) = (&spec, &spec_path) {
        same_size(s, &gt, p, &gt_path)?;
    }
    let t1 = std::time::Instant::now();
    let (vm, leak) = rayon::join(
        || view_metrics(&pred.data, &gt.data, w, h, mask.as_deref()),
        || {
            spec.as_ref()
                .map(|s| specular_leak(&pred.data, &gt.data, &s.data, w, h, mask.as_deref()))
                .transpose()
        },
    );
    let vm = vm.with_context(|| format!("scoring {}", pred_path.display()))?;
    let leak = leak
        .with_context(|| format!("scoring {}", pred_path.display()))?
        .map(|l| 100.0 * l);
    drop((mask, spec));
    let t2 = std::time::Instant::now();
    on_view(
        name,
        ScoredImages {
            pred: (pred, pred_info),
            gt: (gt, gt_info),
        },
    );
    tracing::debug!(
        view = name,
        decoded_s = (t1 - t0).as_secs_f64(),
        scored_s = (t2 - t1).as_secs_f64(),
        hook_s = t2.elapsed().as_secs_f64(),
        "view scored"
    );
    Ok(ViewScore {
        name: name.to_string(),
        rmse_x100: 100.0 * vm.rmse,
        ssim: vm.ssim,
        specular_leak_x100: leak,
    })
}

/// Scores every ground-truth view against the prediction of the same name.
pub fn evaluate(dirs: &EvalDirs) -> Result<EvalReport> {
    evaluate_with(dirs, &|_, _| {})
}

/// [`evaluate`], handing each view's decoded prediction and ground truth to `on_view` after it is scored
/// (called from several threads at once, once per view, before the report is returned).
pub fn evaluate_with(
    dirs: &EvalDirs,
    on_view: &(dyn Fn(&str, ScoredImages) + Sync),
) -> Result<EvalReport> {
    let names = image_names_in(&dirs.diffuse)?;
    if names.is_empty() {
        bail!("{}: no ground-truth images found", dirs.diffuse.display());
    }
    // Views are scored side by side in batches of about EVAL_BATCH_PIXELS (each holds three or four float
    // images while it is scored): paper-size views all at once, 24-megapixel views one at a time.
    let first = view_score(dirs, &names[0], on_view)?;
    let pixels = image_pixels(&dirs.diffuse.join(&names[0])).max(1);
    let batch = (EVAL_BATCH_PIXELS / pixels).clamp(1, names.len());
    let mut views = vec![first];
    for chunk in names[1..].chunks(batch) {
        let scored = chunk
            .par_iter()
            .map(|name| view_score(dirs, name, on_view))
            .collect::<Result<Vec<_>>>()?;
        views.extend(scored);
    }
    let summarise = |v: Vec<f64>| summary_from_values(&v).context("no views");
    let leaks: Option<Vec<f64>> = views.iter().map(|v| v.specular_leak_x100).collect();
    Ok(EvalReport {
        rmse_x100: summarise(views.iter().map(|v| v.rmse_x100).collect())?,
        ssim: summarise(views.iter().map(|v| v.ssim).collect())?,
        specular_leak_x100: leaks.and_then(|l| summary_from_values(&l)),
        views,
    })
}

/// The table printed without `--json`.
pub fn table_from_report(r: &EvalReport, dirs: &EvalDirs) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "pred {}  vs  gt {}",
        dirs.pred.display(),
        dirs.diffuse.display()
    );
    let _ = writeln!(
        s,
        "{:<28} {:>10} {:>8} {:>10}",
        "view", "RMSEx100", "SSIM", "leakx100"
    );
    for v in &r.views {
        let leak = v
            .specular_leak_x100
            .map_or("-".to_string(), |l| format!("{l:.3}"));
        let _ = writeln!(
            s,
            "{:<28} {:>10.3} {:>8.4} {:>10}",
            v.name, v.rmse_x100, v.ssim, leak
        );
    }
    type Column = fn(&Summary) -> f64;
    let rows: [(&str, Column); 3] = [
        ("mean", |x| x.mean),
        ("median", |x| x.median),
        ("SD", |x| x.sd),
    ];
    for (label, f) in rows {
        let leak = r
            .specular_leak_x100
            .as_ref()
            .map_or("-".to_string(), |l| format!("{:.3}", f(l)));
        let _ = writeln!(
            s,
            "{:<28} {:>10.3} {:>8.4} {:>10}",
            label,
            f(&r.rmse_x100),
            f(&r.ssim),
            leak
        );
    }
    let _ = writeln!(
        s,
        "{:<28} {:>10.3} {:>8.3}",
        "RSD (%)", r.rmse_x100.rsd, r.ssim.rsd
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use colmap_io::{write_image, FileFormat};
    use std::sync::Mutex;

    /// Writes `img` as an 8-bit linear-coded RGB PNG at `dir/name`.
    fn put(dir: &Path, name: &str, img: &RgbImage) {
        std::fs::create_dir_all(dir).unwrap();
        let info = ImageInfo {
            format: FileFormat::Png,
            bit_depth: 8,
            channels: 3,
            encoding: Encoding::Linear,
        };
        write_image(dir.join(name), img, &info).unwrap();
    }

    fn pattern(w: u32, h: u32, seed: u32) -> RgbImage {
        let mut img = RgbImage::new(w, h);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = ((i as u32 * 37 + seed * 11) % 200) as f32 / 255.0;
        }
        img
    }

    #[test]
    fn the_hook_gets_each_scored_view_once_with_its_decoded_files() {
        let dir = tempfile::tempdir().unwrap();
        let (gt_dir, pred_dir) = (dir.path().join("gt"), dir.path().join("pred"));
        let names = ["a.png", "b.png", "c.png"];
        for (k, name) in names.iter().enumerate() {
            put(&gt_dir, name, &pattern(24, 16, k as u32));
            put(&pred_dir, name, &pattern(24, 16, k as u32 + 1));
        }
        let dirs = eval_dirs_from_args(&pred_dir, &gt_dir, None);
        let seen = Mutex::new(Vec::new());
        let report = evaluate_with(&dirs, &|name, images| {
            let (pred, _) = read_image(pred_dir.join(name), Encoding::Linear).unwrap();
            let (gt, _) = read_image(gt_dir.join(name), Encoding::Linear).unwrap();
            assert_eq!(images.pred.0.data, pred.data, "{name}: prediction");
            assert_eq!(images.gt.0.data, gt.data, "{name}: ground truth");
            assert_eq!(images.gt.1.format, FileFormat::Png);
            seen.lock().unwrap().push(name.to_string());
        })
        .unwrap();
        let mut seen = seen.into_inner().unwrap();
        seen.sort();
        assert_eq!(seen, names);
        // The hook changes nothing of the scores.
        let plain = evaluate(&dirs).unwrap();
        for (a, b) in report.views.iter().zip(&plain.views) {
            assert_eq!((a.rmse_x100, a.ssim), (b.rmse_x100, b.ssim), "{}", a.name);
            assert!(
                a.rmse_x100 > 0.0,
                "{}: a different prediction scores 0",
                a.name
            );
        }
    }
}
