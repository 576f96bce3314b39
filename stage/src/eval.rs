//! `hlr eval`: the paper's Section 5 scores of predicted highlight-free images against ground truth.
//!
//! Scores are computed on the images as stored (8-bit or 16-bit code values scaled to [0, 1], the display
//! encoding the paper's figures and tables use), per view inside the bounding box of the view's mask: RMSE×100 and
//! SSIM; across views mean, median, SD and RSD (Table 2); and where ground-truth specular images exist, the
//! specular-leak figure (how much highlight is left where the truth has the strongest highlights).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use colmap_io::{read_image, Encoding, RgbImage};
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
    Ok(read_image(path, Encoding::Linear)?.0)
}

fn same_size(a: &RgbImage, b: &RgbImage, a_path: &Path, b_path: &Path) -> Result<()> {
    if (a.width, a.height) != (b.width, b.height) {
        bail!(
            "{} is {}x{} but {} is {}x{}",
            a_path.display(),
            a.width,
            a.height,
            b_path.display(),
            b.width,
            b.height
        );
    }
    Ok(())
}

/// The scores of view `name` (its ground truth, prediction and, where given, mask and true specular).
fn view_score(dirs: &EvalDirs, name: &str) -> Result<ViewScore> {
    let gt_path = dirs.diffuse.join(name);
    let pred_path = dirs.pred.join(name);
    if !pred_path.is_file() {
        bail!(
            "{}: prediction missing for ground-truth view {name}",
            pred_path.display()
        );
    }
    let gt = stored_values(&gt_path)?;
    let pred = stored_values(&pred_path)?;
    same_size(&pred, &gt, &pred_path, &gt_path)?;
    let (w, h) = (gt.width as usize, gt.height as usize);
    let mask = match &dirs.mask {
        Some(d) => {
            let p = d.join(name);
            let m = stored_values(&p)?;
            same_size(&m, &gt, &p, &gt_path)?;
            Some(
                m.data
                    .chunks_exact(3)
                    .map(|c| c[0] + c[1] + c[2] > 1.5)
                    .collect::<Vec<bool>>(),
            )
        }
        None => None,
    };
    let vm = view_metrics(&pred.data, &gt.data, w, h, mask.as_deref())
        .with_context(|| format!("scoring {}", pred_path.display()))?;
    let leak = match &dirs.specular {
        Some(d) if d.join(name).is_file() => {
            let p = d.join(name);
            let s = stored_values(&p)?;
            same_size(&s, &gt, &p, &gt_path)?;
            Some(100.0 * specular_leak(&pred.data, &gt.data, &s.data, w, h, mask.as_deref())?)
        }
        _ => None,
    };
    Ok(ViewScore {
        name: name.to_string(),
        rmse_x100: 100.0 * vm.rmse,
        ssim: vm.ssim,
        specular_leak_x100: leak,
    })
}

/// Scores every ground-truth view against the prediction of the same name.
pub fn evaluate(dirs: &EvalDirs) -> Result<EvalReport> {
    let names = image_names_in(&dirs.diffuse)?;
    if names.is_empty() {
        bail!("{}: no ground-truth images found", dirs.diffuse.display());
    }
    // Views are scored side by side in batches of about EVAL_BATCH_PIXELS (each holds three or four float
    // images while it is scored): paper-size views all at once, 24-megapixel views one at a time.
    let first = view_score(dirs, &names[0])?;
    let pixels = image_pixels(&dirs.diffuse.join(&names[0])).max(1);
    let batch = (EVAL_BATCH_PIXELS / pixels).clamp(1, names.len());
    let mut views = vec![first];
    for chunk in names[1..].chunks(batch) {
        let scored = chunk
            .par_iter()
            .map(|name| view_score(dirs, name))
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
