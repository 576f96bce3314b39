//! `O/hlr/report.html`: a page to look at a run — per view the input, the highlight-free image, the specular
//! part and, with ground truth, the truth and the error — plus the estimated light and the optimisation.
//!
//! Written by `hlr run` inside its atomic output, and rebuilt by `hlr report O` from a finished run: everything
//! it shows comes from the run's files (`hlr/report.json`, `hlr/lighting.json`, the output images,
//! `hlr/specular/`), the input images at `report.json`'s `"images_path"`, and ground truth at
//! `<workspace>/ground_truth` (as `hlr synth` writes it) or `--gt`. The page is self-contained: pictures are
//! PNG files in `O/hlr/report/`, plots are inline SVG, no network, no script but a few lines that count the
//! pictures that loaded (for people, and for the headless-browser test). Scores are `hlr eval`'s, computed by
//! its own functions.

mod pictures;

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result};
use colmap_io::image_file::Encoding;
use colmap_io::read_image;
use hlr_solver::sh::SH_COUNT;
use rayon::prelude::*;
use serde_json::Value;

use crate::cli::ReportArgs;
use crate::eval::{eval_dirs_from_args, evaluate_with, EvalReport, ScoredImages, ViewScore};
use pictures::{Hemisphere, History};

/// The page, relative to the output folder.
pub const REPORT_HTML: &str = "hlr/report.html";
/// The folder of the page's pictures, relative to the output folder.
pub const REPORT_ASSETS: &str = "hlr/report";
/// The assets folder as the page links it (relative to the page).
const ASSETS_LINK: &str = "report";

/// Runs `hlr report O`: rebuilds `O/hlr/report.html` and `O/hlr/report/` from a finished run. Both are
/// written beside the final ones (`report.html.partial`, `report.partial/`) and renamed into place, so a
/// failed rebuild leaves the old report as it was. It holds `O`'s lock while it works, as `hlr run` does: a
/// run replacing `O`, or another `hlr report O`, makes it stop at once naming that command (and the other
/// way round).
pub fn run(args: &ReportArgs, quiet: bool) -> Result<()> {
    let root = &args.out;
    let no_run = || {
        anyhow::anyhow!(
            "{}: no hlr/report.json here; is this the output folder of a finished `hlr run`?",
            root.display()
        )
    };
    if !root.join("hlr/report.json").is_file() {
        return Err(no_run());
    }
    let _lock = crate::output_lock::OutputLock::acquire(root)?;
    if !root.join("hlr/report.json").is_file() {
        return Err(no_run());
    }
    let html = root.join(REPORT_HTML);
    let assets = root.join(REPORT_ASSETS);
    let html_tmp = root.join("hlr/report.html.partial");
    let assets_tmp = root.join("hlr/report.partial");
    let assets_old = root.join("hlr/report.old");
    for stale in [&assets_tmp, &assets_old] {
        if stale.exists() {
            std::fs::remove_dir_all(stale)
                .with_context(|| format!("removing the stale {}", stale.display()))?;
        }
    }
    let built = build_report(root, args.gt.as_deref(), &html_tmp, &assets_tmp, false);
    if let Err(e) = built {
        let _ = std::fs::remove_file(&html_tmp);
        let _ = std::fs::remove_dir_all(&assets_tmp);
        return Err(e);
    }
    if assets.exists() {
        std::fs::rename(&assets, &assets_old)
            .with_context(|| format!("moving the old {} aside", assets.display()))?;
    }
    std::fs::rename(&assets_tmp, &assets)
        .with_context(|| format!("renaming {} to {}", assets_tmp.display(), assets.display()))?;
    std::fs::rename(&html_tmp, &html)
        .with_context(|| format!("renaming {} to {}", html_tmp.display(), html.display()))?;
    if assets_old.exists() {
        std::fs::remove_dir_all(&assets_old)
            .with_context(|| format!("removing {}", assets_old.display()))?;
    }
    if !quiet {
        println!("{}", html.display());
    }
    Ok(())
}

/// Writes `root/hlr/report.html` and its pictures in `root/hlr/report/` for the run whose files are in `root`
/// (the output folder, or `hlr run`'s `O.partial` before it is renamed). Returns the page's path. Thumbnails
/// already in `root/hlr/report/` under the page's names (`hlr run` writes them as it writes each view, see
/// [`write_view_thumbnail`]) are used as they are.
pub fn write_report(root: &Path, gt: Option<&Path>) -> Result<PathBuf> {
    let html = root.join(REPORT_HTML);
    build_report(root, gt, &html, &root.join(REPORT_ASSETS), true)?;
    Ok(html)
}

/// One view as `report.json` lists it.
#[derive(Debug, Clone)]
struct ViewRecord {
    name: String,
    covered: u64,
    usable: u64,
    saturated: u64,
    /// The evidence test's per-channel gains and confident pixels, where it ran.
    evidence: Option<([f64; 3], u64)>,
}

/// An input image the run found damaged and copied through unchanged (`--skip-bad-images`).
#[derive(Debug, Clone)]
struct SkippedRecord {
    name: String,
    reason: String,
}

/// What the page shows of the run, from `report.json` and `lighting.json`.
#[derive(Debug, Clone)]
struct RunRecord {
    report: Value,
    views: Vec<ViewRecord>,
    skipped: Vec<SkippedRecord>,
    images_path: Option<PathBuf>,
    workspace: Option<PathBuf>,
    input_is_linear: bool,
    chroma: [f64; 3],
    light: [f64; SH_COUNT],
    histories: Vec<History>,
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", path.display()))
}

fn floats<const N: usize>(v: &Value, path: &Path, key: &str) -> Result<[f64; N]> {
    let arr = v
        .get(key)
        .and_then(Value::as_array)
        .filter(|a| a.len() == N)
        .with_context(|| format!("{}: \"{key}\" is not a list of {N} numbers", path.display()))?;
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(arr) {
        *o = x
            .as_f64()
            .with_context(|| format!("{}: \"{key}\" holds a non-number", path.display()))?;
    }
    Ok(out)
}

/// Reads the run's `report.json` and `lighting.json` from `root/hlr`.
fn run_record_from(root: &Path) -> Result<RunRecord> {
    let report_path = root.join("hlr/report.json");
    let lighting_path = root.join("hlr/lighting.json");
    let report = read_json(&report_path)?;
    let lighting = read_json(&lighting_path)?;
    let views = report
        .get("views")
        .and_then(Value::as_array)
        .with_context(|| format!("{}: no \"views\" list", report_path.display()))?
        .iter()
        .map(|v| {
            let name = v
                .get("name")
                .and_then(Value::as_str)
                .with_context(|| format!("{}: a view without a name", report_path.display()))?;
            crate::output::checked_relative(name)
                .with_context(|| format!("{}: view {name:?}", report_path.display()))?;
            let count = |k: &str| v.get(k).and_then(Value::as_u64).unwrap_or(0);
            Ok(ViewRecord {
                name: name.to_string(),
                covered: count("covered"),
                usable: count("usable"),
                saturated: count("saturated"),
                evidence: v.get("evidence").and_then(|e| {
                    let g = e.get("gains")?.as_array()?;
                    let gain = |k: usize| g.get(k).and_then(Value::as_f64);
                    Some((
                        [gain(0)?, gain(1)?, gain(2)?],
                        e.get("confident_pixels")?.as_u64()?,
                    ))
                }),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let skipped = report
        .get("skipped_images")
        .and_then(Value::as_array)
        .map(|list| {
            list.iter()
                .map(|v| {
                    let text =
                        |k: &str| v.get(k).and_then(Value::as_str).unwrap_or("?").to_string();
                    SkippedRecord {
                        name: text("name"),
                        reason: text("reason"),
                    }
                })
                .collect()
        })
        .unwrap_or_default();
    let path_of = |k: &str| report.get(k).and_then(Value::as_str).map(PathBuf::from);
    let histories = lighting
        .get("stages")
        .and_then(Value::as_array)
        .map(|stages| {
            stages
                .iter()
                .map(|s| History {
                    stage: s
                        .get("model")
                        .and_then(Value::as_str)
                        .unwrap_or("?")
                        .to_string(),
                    terms: s
                        .get("history")
                        .and_then(Value::as_array)
                        .map(|h| {
                            h.iter()
                                .map(|t| {
                                    ["total", "data", "nn", "osp"].map(|k| {
                                        t.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN)
                                    })
                                })
                                .collect()
                        })
                        .unwrap_or_default(),
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(RunRecord {
        input_is_linear: report
            .pointer("/settings/input_encoding")
            .and_then(Value::as_str)
            == Some("linear"),
        images_path: path_of("images_path"),
        workspace: path_of("workspace"),
        views,
        skipped,
        chroma: floats(&lighting, &lighting_path, "chromaticity")?,
        light: floats(&lighting, &lighting_path, "sh_coefficients")?,
        histories,
        report,
    })
}

/// The ground truth to compare with: `--gt`, else `<workspace>/ground_truth` where it holds `diffuse/`.
fn ground_truth_root(rec: &RunRecord, gt: Option<&Path>) -> Option<PathBuf> {
    match gt {
        Some(g) => Some(g.to_path_buf()),
        None => rec
            .workspace
            .as_ref()
            .map(|w| w.join("ground_truth"))
            .filter(|g| g.join("diffuse").is_dir()),
    }
}

/// The pictures of one view, as links relative to the page (`None`: the file was missing or unreadable,
/// with the reason).
#[derive(Debug, Default)]
struct ViewPictures {
    input: Option<String>,
    clean: Option<String>,
    specular: Option<String>,
    gt: Option<String>,
    error: Option<String>,
    problems: Vec<String>,
}

/// Reads an image as stored (code values scaled to [0, 1], no decoding).
fn stored(path: &Path) -> Result<(colmap_io::RgbImage, colmap_io::ImageInfo)> {
    Ok(read_image(path, Encoding::Linear)?)
}

/// The display thumbnail of an image as stored; `gain` scales the display values.
fn thumb_from(
    (img, info): (colmap_io::RgbImage, colmap_io::ImageInfo),
    linear_integer: bool,
    gain: f32,
) -> colmap_io::RgbImage {
    let light = pictures::linear_from_stored(img, &info, linear_integer);
    pictures::display_thumbnail_from_linear(&light, gain)
}

/// Reads an image as stored and makes its display thumbnail.
fn thumb_of(path: &Path, linear_integer: bool, gain: f32) -> Result<colmap_io::RgbImage> {
    Ok(thumb_from(stored(path)?, linear_integer, gain))
}

/// The file name of view `index`'s thumbnail `slot` in the assets folder.
fn thumbnail_file(index: usize, slot: &str) -> String {
    format!("view{index:03}-{slot}.png")
}

/// One of a view's thumbnails that `hlr run` makes from the images it holds (linear light), so the page it
/// writes at the end need not decode them again from the files (at 24 Mpixel, seconds per image). One at a
/// time: each of a view's full-resolution images can then go as soon as its files and thumbnail are written.
pub enum ViewThumbnail<'a> {
    /// The input image, as its file stores it.
    Input(&'a colmap_io::StoredImage),
    /// The highlight-free image.
    Clean(&'a colmap_io::RgbImage),
    /// The specular part.
    Specular(&'a colmap_io::RgbImage),
}

/// Writes view `index`'s thumbnail `of` into `assets`, under the name the page links.
pub fn write_view_thumbnail(assets: &Path, index: usize, of: ViewThumbnail<'_>) -> Result<()> {
    let (slot, thumb) = match of {
        ViewThumbnail::Input(stored) => (
            SLOT_INPUT,
            pictures::display_thumbnail_from_stored(stored, 1.0),
        ),
        ViewThumbnail::Clean(img) => (
            SLOT_CLEAN,
            pictures::display_thumbnail_from_linear(img, 1.0),
        ),
        ViewThumbnail::Specular(img) => (
            SLOT_SPECULAR,
            pictures::display_thumbnail_from_linear(img, pictures::SPECULAR_DISPLAY_GAIN),
        ),
    };
    pictures::write_png(&assets.join(thumbnail_file(index, slot)), &thumb)
}

const SLOT_INPUT: &str = "input";
const SLOT_CLEAN: &str = "highlight-free";
const SLOT_SPECULAR: &str = "specular";

/// A decoded image as stored, or why it could not be read.
type Decoded = Result<(colmap_io::RgbImage, colmap_io::ImageInfo)>;

/// The pictures of a view that compare it with its ground truth: the highlight-free thumbnail (unless
/// `clean_ready`: already in the assets), the ground truth's, and the error map, links and problems.
#[derive(Debug, Default)]
struct ComparedPictures {
    clean: Option<String>,
    gt: Option<String>,
    error: Option<String>,
    problems: Vec<String>,
}

/// Writes the thumbnail `made` of view `index`'s `slot` into `assets`: its link, or the problem in `problems`.
fn put_thumbnail(
    assets: &Path,
    index: usize,
    slot: &str,
    made: Result<colmap_io::RgbImage>,
    problems: &mut Vec<String>,
) -> Option<String> {
    let file = thumbnail_file(index, slot);
    match made.and_then(|img| pictures::write_png(&assets.join(&file), &img)) {
        Ok(()) => Some(format!("{ASSETS_LINK}/{file}")),
        Err(e) => {
            problems.push(format!("{slot}: {e:#}"));
            None
        }
    }
}

/// Makes view `index`'s comparison pictures from its decoded prediction and, where it has one, ground truth.
fn compared_pictures(
    index: usize,
    pred: Decoded,
    gt: Option<Decoded>,
    assets: &Path,
    linear_integer: bool,
    clean_ready: bool,
) -> ComparedPictures {
    let mut pics = ComparedPictures::default();
    let problems = &mut pics.problems;
    if let Some(gt) = gt {
        let err = match (&pred, &gt) {
            (Ok((p, _)), Ok((g, _))) => {
                pictures::error_thumbnail_from_pair(p, g, pictures::THUMB_WIDTH)
                    .context("prediction and ground truth differ in size")
            }
            (Err(e), _) | (_, Err(e)) => Err(anyhow::anyhow!("{e:#}")),
        };
        pics.error = put_thumbnail(assets, index, "error", err, problems);
        let gt_thumb = gt.map(|s| thumb_from(s, false, 1.0));
        pics.gt = put_thumbnail(assets, index, "gt", gt_thumb, problems);
    }
    pics.clean = if clean_ready {
        Some(format!(
            "{ASSETS_LINK}/{}",
            thumbnail_file(index, SLOT_CLEAN)
        ))
    } else {
        let clean = pred.map(|s| thumb_from(s, linear_integer, 1.0));
        put_thumbnail(assets, index, SLOT_CLEAN, clean, problems)
    };
    pics
}

/// Writes view `index`'s thumbnails into `assets`. With `premade`, thumbnails already in `assets` (written
/// by `hlr run` from the images in memory) are linked as they are instead of being made from the files.
/// `compared`: the comparison pictures already made while the view was scored.
#[allow(clippy::too_many_arguments)]
fn view_pictures(
    index: usize,
    view: &ViewRecord,
    rec: &RunRecord,
    pred_dir: &Path,
    root: &Path,
    gt_diffuse: Option<&Path>,
    assets: &Path,
    premade: bool,
    compared: Option<ComparedPictures>,
) -> ViewPictures {
    let mut pics = ViewPictures::default();
    let ready = |slot: &str| premade && assets.join(thumbnail_file(index, slot)).is_file();
    let link = |slot: &str| Some(format!("{ASSETS_LINK}/{}", thumbnail_file(index, slot)));
    let mut problems = Vec::new();
    let name = &view.name;
    if ready(SLOT_INPUT) {
        pics.input = link(SLOT_INPUT);
    } else if let Some(dir) = &rec.images_path {
        let input = thumb_of(&dir.join(name), rec.input_is_linear, 1.0);
        pics.input = put_thumbnail(assets, index, SLOT_INPUT, input, &mut problems);
    } else {
        problems.push("input: report.json records no images_path".into());
    }
    pics.specular = if ready(SLOT_SPECULAR) {
        link(SLOT_SPECULAR)
    } else {
        let spec = thumb_of(
            &root.join("hlr/specular").join(name),
            rec.input_is_linear,
            pictures::SPECULAR_DISPLAY_GAIN,
        );
        put_thumbnail(assets, index, SLOT_SPECULAR, spec, &mut problems)
    };
    let gt_path = gt_diffuse.map(|d| d.join(name)).filter(|p| p.is_file());
    let clean_ready = ready(SLOT_CLEAN);
    let compared = match compared {
        Some(c) => c,
        // Nothing to decode: the highlight-free thumbnail is there and there is no ground truth.
        None if clean_ready && gt_path.is_none() => ComparedPictures {
            clean: link(SLOT_CLEAN),
            ..ComparedPictures::default()
        },
        // The prediction is decoded once, for its thumbnail and the error map.
        None => compared_pictures(
            index,
            stored(&pred_dir.join(name)),
            gt_path.map(|p| stored(&p)),
            assets,
            rec.input_is_linear,
            clean_ready,
        ),
    };
    pics.clean = compared.clean;
    pics.gt = compared.gt;
    pics.error = compared.error;
    problems.extend(compared.problems);
    pics.problems = problems;
    pics
}

/// `s` safe inside HTML text and attribute values.
fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// A JSON value as a short table cell.
fn cell(v: &Value) -> String {
    match v {
        Value::Number(n) => match n.as_f64() {
            Some(f) if n.is_f64() && f != 0.0 && !(0.01..1e5).contains(&f.abs()) => {
                format!("{f:.3e}")
            }
            Some(f) if n.is_f64() => format!("{f:.4}"),
            _ => n.to_string(),
        },
        Value::String(s) => escape(s),
        Value::Null => "–".into(),
        other => escape(&other.to_string()),
    }
}

/// A `<figure>` with the picture, or a note where it could not be made.
fn figure(link: &Option<String>, caption: &str, alt: &str) -> String {
    match link {
        Some(src) => format!(
            "<figure><img src=\"{}\" alt=\"{}\" width=\"{}\"><figcaption>{caption}</figcaption></figure>",
            escape(src),
            escape(alt),
            pictures::THUMB_WIDTH
        ),
        None => format!(
            "<figure class=\"missing\"><div>not available</div><figcaption>{caption}</figcaption></figure>"
        ),
    }
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:16px;color:#222;background:#fff}\
h1{font-size:20px}h2{font-size:17px;margin-top:28px}\
table.kv td,table.kv th{padding:2px 10px;text-align:left;font-size:13px}\
table.kv th{background:#f0f0f0}\
.view{display:flex;flex-wrap:wrap;align-items:flex-start;gap:6px;border-top:1px solid #ddd;padding:8px 0}\
.view .meta{width:140px;font-size:13px}.view .meta b{font-size:14px;word-break:break-all}\
figure{margin:0}.view img{width:230px;height:auto}figcaption{font-size:12px;color:#555;text-align:center}\
figure.missing div{width:230px;height:60px;background:#f4f4f4;color:#999;display:flex;align-items:center;justify-content:center}\
.swatch{display:inline-block;width:64px;height:64px;border:1px solid #999;vertical-align:middle;margin-right:10px}\
.row{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start}\
.problems{color:#a33;font-size:12px}#load-status{font-size:12px;color:#777}";

/// Counts the pictures that loaded into `#load-status` once the page has loaded (no network, no library).
const LOAD_SCRIPT: &str = "<script>window.addEventListener('load',function(){\
var imgs=Array.prototype.slice.call(document.images);\
var ok=imgs.filter(function(i){return i.complete&&i.naturalWidth>0;}).length;\
var rows=document.querySelectorAll('.view').length;\
var el=document.getElementById('load-status');\
el.setAttribute('data-status',JSON.stringify({imgs:imgs.length,loaded:ok,rows:rows}));\
el.textContent='pictures loaded: '+ok+' of '+imgs.length+'; views: '+rows;});</script>";

/// Writes the page to `html` and its pictures into `assets` (created), for the run in `root`.
fn build_report(
    root: &Path,
    gt: Option<&Path>,
    html: &Path,
    assets: &Path,
    premade: bool,
) -> Result<()> {
    let rec = run_record_from(root)?;
    std::fs::create_dir_all(assets).with_context(|| format!("creating {}", assets.display()))?;
    let gt_root = ground_truth_root(&rec, gt);
    let pred_dir = ["images", "dense/images"]
        .iter()
        .map(|s| root.join(s))
        .find(|p| p.is_dir())
        .unwrap_or_else(|| root.join("images"));

    // Scores exactly as `hlr eval --pred O --gt G` computes them; each view's comparison pictures are made
    // from the images the scoring decoded (at 24 Mpixel, decoding them again would cost seconds a view).
    let mut notes = Vec::new();
    let index_of: HashMap<&str, usize> = rec
        .views
        .iter()
        .enumerate()
        .map(|(i, v)| (v.name.as_str(), i))
        .collect();
    let compared: Mutex<HashMap<usize, ComparedPictures>> = Mutex::new(HashMap::new());
    let picture_scored = |name: &str, images: ScoredImages| {
        let Some(&index) = index_of.get(name) else {
            return;
        };
        let clean_ready = premade && assets.join(thumbnail_file(index, SLOT_CLEAN)).is_file();
        let pics = compared_pictures(
            index,
            Ok(images.pred),
            Some(Ok(images.gt)),
            assets,
            rec.input_is_linear,
            clean_ready,
        );
        if let Ok(mut map) = compared.lock() {
            map.insert(index, pics);
        }
    };
    let (scores, gt_diffuse): (Option<EvalReport>, Option<PathBuf>) = match &gt_root {
        Some(g) => {
            let dirs = eval_dirs_from_args(root, g, None);
            match evaluate_with(&dirs, &picture_scored) {
                Ok(r) => (Some(r), Some(dirs.diffuse)),
                Err(e) => {
                    notes.push(format!("ground truth at {}: {e:#}", g.display()));
                    (None, Some(dirs.diffuse))
                }
            }
        }
        None => (None, None),
    };
    let by_name: HashMap<&str, &ViewScore> = scores
        .iter()
        .flat_map(|r| r.views.iter().map(|v| (v.name.as_str(), v)))
        .collect();

    // A view whose scoring failed has no pictures yet: they are made from the files below.
    let mut compared = compared.into_inner().unwrap_or_default();
    let compared: Vec<Option<ComparedPictures>> =
        (0..rec.views.len()).map(|i| compared.remove(&i)).collect();
    let pics: Vec<ViewPictures> = rec
        .views
        .par_iter()
        .zip(compared)
        .enumerate()
        .map(|(i, (v, c))| {
            view_pictures(
                i,
                v,
                &rec,
                &pred_dir,
                root,
                gt_diffuse.as_deref(),
                assets,
                premade,
                c,
            )
        })
        .collect();

    let mut lighting_files = Vec::new();
    let spheres = [
        (
            "radiance",
            pictures::radiance_spheres(&rec.light, rec.chroma, pictures::SPHERE_SIZE),
        ),
        (
            "shading",
            pictures::shading_spheres(&rec.light, rec.chroma, pictures::SPHERE_SIZE),
        ),
    ];
    for (what, pair) in &spheres {
        for (img, half) in pair.iter().zip([Hemisphere::Front, Hemisphere::Back]) {
            let file = format!(
                "{what}-{}.png",
                if half == Hemisphere::Front {
                    "front"
                } else {
                    "back"
                }
            );
            pictures::write_png(&assets.join(&file), img)?;
            lighting_files.push(format!("{ASSETS_LINK}/{file}"));
        }
    }
    let plots = rec
        .histories
        .iter()
        .map(|h| pictures::objective_plot_svg(h, 560, 320))
        .collect::<Result<Vec<_>>>()?;

    let page = page_from(
        &rec,
        root,
        &pics,
        &by_name,
        scores.as_ref(),
        gt_root.as_deref(),
        &notes,
        &lighting_files,
        &plots,
    );
    std::fs::write(html, page).with_context(|| format!("writing {}", html.display()))?;
    Ok(())
}

/// The HTML of the page.
#[allow(clippy::too_many_arguments)]
fn page_from(
    rec: &RunRecord,
    root: &Path,
    pics: &[ViewPictures],
    by_name: &HashMap<&str, &ViewScore>,
    scores: Option<&EvalReport>,
    gt_root: Option<&Path>,
    notes: &[String],
    lighting_files: &[String],
    plots: &[String],
) -> String {
    let mut h = String::new();
    let out_name = rec
        .report
        .get("output")
        .and_then(Value::as_str)
        .map(str::to_string)
        .unwrap_or_else(|| root.display().to_string());
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>hlr report: {}</title><style>{STYLE}</style></head><body>\n",
        escape(&out_name)
    );
    let _ = writeln!(h, "<h1>hlr run: {}</h1>", escape(&out_name));
    let _ = writeln!(
        h,
        "<p>workspace {} &middot; {} views{}</p>",
        escape(
            &rec.workspace
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default()
        ),
        rec.views.len(),
        match gt_root {
            Some(g) => format!(
                " &middot; ground truth {}",
                escape(&g.display().to_string())
            ),
            None => " &middot; no ground truth".into(),
        }
    );
    for n in notes {
        let _ = writeln!(h, "<p class=\"problems\">{}</p>", escape(n));
    }
    if let Some(s) = scores {
        let _ = writeln!(
            h,
            "<h2>Scores against the ground-truth diffuse (as <code>hlr eval</code>: inside the mask's bounding box, stored values)</h2>\n<table class=\"kv\"><tr><th></th><th>RMSE&times;100</th><th>SSIM</th><th>specular leak&times;100</th></tr>"
        );
        type Statistic = fn(&hlr_solver::metrics::Summary) -> f64;
        let rows: [(&str, Statistic); 3] = [
            ("mean", |x| x.mean),
            ("median", |x| x.median),
            ("SD", |x| x.sd),
        ];
        for (label, f) in rows {
            let leak = s
                .specular_leak_x100
                .as_ref()
                .map_or("–".to_string(), |l| format!("{:.3}", f(l)));
            let _ = writeln!(
                h,
                "<tr><td>{label}</td><td>{:.3}</td><td>{:.4}</td><td>{leak}</td></tr>",
                f(&s.rmse_x100),
                f(&s.ssim)
            );
        }
        let _ = writeln!(
            h,
            "<tr><td>RSD (%)</td><td>{:.2}</td><td>{:.2}</td><td></td></tr></table>",
            s.rmse_x100.rsd, s.ssim.rsd
        );
    }

    if !rec.skipped.is_empty() {
        let _ = writeln!(
            h,
            "<h2>Damaged images, skipped</h2><p class=\"problems\">{} input images are damaged: copied through unchanged to the output and left out of the separation (<code>--skip-bad-images</code>).</p><table class=\"kv\" id=\"skipped-images\"><tr><th>image</th><th>what is wrong</th></tr>",
            rec.skipped.len()
        );
        for k in &rec.skipped {
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td>{}</td></tr>",
                escape(&k.name),
                escape(&k.reason)
            );
        }
        h.push_str("</table>\n");
    }
    let _ = writeln!(h, "<h2>Views</h2><p>input &middot; highlight-free &middot; specular &times;{} &middot; ground-truth diffuse &middot; |highlight-free &minus; GT| (mean of channels; white-yellow at {:.2} and above)</p>", pictures::SPECULAR_DISPLAY_GAIN, pictures::ERROR_FULL_SCALE);
    for (v, p) in rec.views.iter().zip(pics) {
        let _ = write!(
            h,
            "<div class=\"view\" data-name=\"{}\"><div class=\"meta\"><b>{}</b><br>",
            escape(&v.name),
            escape(&v.name)
        );
        match by_name.get(v.name.as_str()) {
            Some(s) => {
                let _ = write!(
                    h,
                    "RMSE&times;100 {:.3}<br>SSIM {:.4}<br>",
                    s.rmse_x100, s.ssim
                );
                if let Some(l) = s.specular_leak_x100 {
                    let _ = write!(h, "leak&times;100 {l:.3}<br>");
                }
            }
            None if scores.is_some() => h.push_str("no ground truth<br>"),
            None => {}
        }
        let _ = write!(
            h,
            "<span style=\"color:#666\">{} px on the mesh, {} used, {} saturated</span>",
            v.covered, v.usable, v.saturated
        );
        if let Some((g, confident)) = v.evidence {
            let _ = write!(
                h,
                "<br><span style=\"color:#666\">evidence: gains {:.2} / {:.2} / {:.2}, {confident} px \
                 confident (hlr/confidence/)</span>",
                g[0], g[1], g[2]
            );
        }
        for prob in &p.problems {
            let _ = write!(h, "<div class=\"problems\">{}</div>", escape(prob));
        }
        h.push_str("</div>");
        h.push_str(&figure(&p.input, "input", &format!("{} input", v.name)));
        h.push_str(&figure(
            &p.clean,
            "highlight-free",
            &format!("{} highlight-free", v.name),
        ));
        h.push_str(&figure(
            &p.specular,
            &format!("specular &times;{}", pictures::SPECULAR_DISPLAY_GAIN),
            &format!("{} specular", v.name),
        ));
        if gt_root.is_some() {
            h.push_str(&figure(
                &p.gt,
                "ground-truth diffuse",
                &format!("{} ground truth", v.name),
            ));
            h.push_str(&figure(&p.error, "|error|", &format!("{} error", v.name)));
        }
        h.push_str("</div>\n");
    }

    let c = rec.chroma;
    let sw = pictures::swatch_colour(c);
    let _ = writeln!(
        h,
        "<h2>Estimated light</h2><p><span class=\"swatch\" style=\"background:rgb({},{},{})\"></span>chromaticity (linear RGB, unit length) ({:.4}, {:.4}, {:.4})</p>",
        sw[0], sw[1], sw[2], c[0], c[1], c[2]
    );
    let captions = [
        "radiance L(&omega;), seen from +z",
        "radiance L(&omega;), seen from &minus;z",
        "shading s(n) of a sphere, from +z",
        "shading s(n) of a sphere, from &minus;z",
    ];
    h.push_str("<div class=\"row\">");
    for (f, cap) in lighting_files.iter().zip(captions) {
        let _ = write!(
            h,
            "<figure><img src=\"{}\" alt=\"{cap}\" width=\"{}\"><figcaption>{cap}</figcaption></figure>",
            escape(f),
            pictures::SPHERE_SIZE
        );
    }
    h.push_str("</div><p style=\"font-size:12px;color:#666\">World axes: +y up on the picture; from +z, +x is to the right. Brightness is normalised per pair; blue marks negative values of the order-2 fit.</p>\n");
    let sh = rec
        .light
        .iter()
        .map(|x| format!("{x:.4}"))
        .collect::<Vec<_>>()
        .join(", ");
    let _ = writeln!(h, "<p style=\"font-size:13px\">SH coefficients [Y00, Y1-1, Y10, Y11, Y2-2, Y2-1, Y20, Y21, Y22]: {sh}</p>");

    h.push_str("<h2>Optimisation</h2><div class=\"row\">");
    for svg in plots {
        let body = svg.find("<svg").map_or(svg.as_str(), |i| &svg[i..]);
        let _ = write!(h, "<div class=\"plot\">{body}</div>");
    }
    h.push_str("</div>\n");
    if let Some(stages) = rec.report.get("stages").and_then(Value::as_array) {
        h.push_str("<table class=\"kv\"><tr><th>stage</th><th>iterations</th><th>stopped by</th><th>objective at start</th><th>at end</th></tr>");
        for s in stages {
            let total = |k: &str| s.pointer(&format!("/{k}/total")).map_or("–".into(), cell);
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                s.get("model").map_or("–".into(), cell),
                s.get("iterations").map_or("–".into(), cell),
                if s.get("converged").and_then(Value::as_bool) == Some(true) {
                    "convergence"
                } else {
                    "iteration cap"
                },
                total("initial"),
                total("final")
            );
        }
        h.push_str("</table>\n");
    }

    h.push_str("<h2>Settings and timings</h2><div class=\"row\">");
    for (title, key) in [("settings", "settings"), ("time (s)", "timings_s")] {
        if let Some(obj) = rec.report.get(key).and_then(Value::as_object) {
            let _ = write!(
                h,
                "<table class=\"kv\"><tr><th colspan=\"2\">{title}</th></tr>"
            );
            for (k, v) in obj {
                let _ = write!(h, "<tr><td>{}</td><td>{}</td></tr>", escape(k), cell(v));
            }
            h.push_str("</table>");
        }
    }
    h.push_str("<table class=\"kv\"><tr><th colspan=\"2\">paths</th></tr>");
    for k in [
        "workspace",
        "images_path",
        "sparse_path",
        "mesh",
        "mesh_origin",
        "layout",
    ] {
        if let Some(v) = rec
            .report
            .get(k)
            .filter(|v| k != "mesh_origin" || !v.is_null())
        {
            let _ = write!(h, "<tr><td>{k}</td><td>{}</td></tr>", cell(v));
        }
    }
    h.push_str("</table></div>\n<p id=\"load-status\"></p>\n");
    h.push_str(LOAD_SCRIPT);
    h.push_str("\n</body></html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escape_covers_markup() {
        assert_eq!(escape("a<b>&\"'"), "a&lt;b&gt;&amp;&quot;&#39;");
    }

    #[test]
    fn a_folder_without_a_run_is_refused_and_left_alone() {
        let t = tempfile::tempdir().unwrap();
        let args = ReportArgs {
            out: t.path().to_path_buf(),
            gt: None,
        };
        let e = run(&args, true).unwrap_err().to_string();
        assert!(e.contains("report.json"), "{e}");
        assert!(!t.path().join("hlr").exists());
    }

    #[test]
    fn a_broken_lighting_json_fails_without_touching_the_old_report() {
        let t = tempfile::tempdir().unwrap();
        let hlr = t.path().join("hlr");
        std::fs::create_dir_all(hlr.join("report")).unwrap();
        std::fs::write(hlr.join("report.html"), "old").unwrap();
        std::fs::write(hlr.join("report.json"), r#"{"views": []}"#).unwrap();
        std::fs::write(hlr.join("lighting.json"), r#"{"chromaticity": [1, 2]}"#).unwrap();
        let args = ReportArgs {
            out: t.path().to_path_buf(),
            gt: None,
        };
        let e = format!("{:#}", run(&args, true).unwrap_err());
        assert!(
            e.contains("lighting.json") && e.contains("chromaticity"),
            "{e}"
        );
        assert_eq!(
            std::fs::read_to_string(hlr.join("report.html")).unwrap(),
            "old"
        );
        assert!(!hlr.join("report.partial").exists() && !hlr.join("report.html.partial").exists());
    }
}
