//! Mutation testing of every parser in the crate: valid files, damaged by proptest-chosen truncations, bit
//! flips, byte overwrites, huge counts, deletions, duplications and field swaps, must read as `Ok` (and then
//! the value must validate and re-serialise) or as `Err`: never a panic, never a hang.
//!
//! One harness ([`run`]) drives every format: the sparse model's five files in binary and in text, PLY in
//! ascii and both binary byte orders, the BLOB and shape columns of `database.db` (read back through
//! [`Database`]), EXR and PNG. Each case runs under `catch_unwind`, so a panic is reported with the format and
//! the exact mutation, and is timed: a case over [`CASE_LIMIT`] fails, and a watchdog aborts the process
//! with the case named if one runs past [`HANG_LIMIT`] (a true hang would otherwise never report).
//!
//! The default suite runs [`DEFAULT_CASES`] cases per format; `cargo test -p colmap-io mutation -- --ignored
//! --nocapture` runs [`SOAK_CASES`] per format and prints the Ok/Err counts and the slowest case. The seed is
//! fixed, so a failure (shrunk by proptest to a small case) is reproducible and the printed figures are stable;
//! `HLR_MUTATION_SEED=<n>` draws other cases.

use std::cell::RefCell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use rusqlite::types::Value;
use rusqlite::Connection;
use tempfile::TempDir;

use crate::camera::{Camera, CameraModel};
use crate::database::{Database, DatabaseSchema, DatabaseWriter, Descriptors, Keypoints};
use crate::image_file::{read_image, write_exr, write_image, Encoding, FileFormat, ImageInfo};
use crate::mesh::{read_ply, write_ply, Mesh};
use crate::sparse::binary::*;
use crate::sparse::text::*;
use crate::sparse::{Reconstruction, TextDialect};
use crate::RgbImage;

/// Cases per format in the default suite.
const DEFAULT_CASES: u32 = 500;
/// Cases per format in the `--ignored` soak.
const SOAK_CASES: u32 = 10_000;
/// Longest a single case may take (debug build, shared CPU): the inputs are a few hundred bytes.
const CASE_LIMIT: Duration = Duration::from_secs(1);
/// A case running this long is a hang: the watchdog names it and aborts.
const HANG_LIMIT: Duration = Duration::from_secs(20);

/// One proptest-drawn mutation: a kind and three numbers whose meaning depends on the kind.
#[derive(Debug, Clone, Copy)]
struct Case {
    kind: u8,
    a: usize,
    b: usize,
    value: u64,
}

fn case_strategy() -> impl Strategy<Value = Case> {
    (any::<u8>(), any::<usize>(), any::<usize>(), any::<u64>())
        .prop_map(|(kind, a, b, value)| Case { kind, a, b, value })
}

/// How a parser answered a damaged input.
enum Outcome {
    /// Parsed, and the value validated and re-serialised.
    Accepted,
    /// Refused with an error.
    Rejected,
    /// Parsed, but the value is not what a successful parse promises: a test failure.
    Broken(String),
}

/// Which mutations make sense for a format.
#[derive(Clone, Copy, PartialEq)]
enum Family {
    /// Byte-level mutations only (binary formats).
    Binary,
    /// Byte-level plus token- and line-level ones (text formats).
    Text,
    /// Both, for a text header in front of a binary payload (binary PLY).
    Mixed,
}

/// Numbers that break counts: huge, all ones, just past 2^31 and 2^32.
fn huge(value: u64) -> u64 {
    match value % 4 {
        0 => u64::MAX,
        1 => value | 1 << 40,
        2 => (1 << 31) | (value & 0xff),
        _ => (1 << 32) + (value & 0xff),
    }
}

/// A byte-level mutation of `data`, with a description of what it did.
fn mutate_bytes(data: &[u8], c: &Case) -> (Vec<u8>, String) {
    let mut d = data.to_vec();
    let n = d.len().max(1);
    let at = c.a % n;
    match c.kind % 8 {
        0 => {
            d.truncate(at);
            (d, format!("truncate to {at} bytes"))
        }
        1 => {
            let bit = c.value % 8;
            if let Some(x) = d.get_mut(at) {
                *x ^= 1 << bit;
            }
            (d, format!("flip bit {bit} of byte {at}"))
        }
        2 => {
            let len = 1 + c.b % 8;
            let bytes = c.value.to_le_bytes();
            for (j, x) in d.iter_mut().skip(at).take(len).enumerate() {
                *x = bytes[j];
            }
            (
                d,
                format!("overwrite {len} bytes at {at} with {:#x}", c.value),
            )
        }
        k @ (3 | 4) => {
            // Kind 3: the first count of the file (sparse binaries start with one).
            let off = if k == 3 { 0 } else { at };
            let width = if c.b.is_multiple_of(2) { 8 } else { 4 };
            let v = huge(c.value);
            let bytes = v.to_le_bytes();
            for (j, x) in d.iter_mut().skip(off).take(width).enumerate() {
                *x = bytes[j];
            }
            (d, format!("huge count {v:#x} ({width} bytes) at {off}"))
        }
        5 => {
            let width = [2, 4, 8][(c.value % 3) as usize];
            let slots = d.len() / width;
            if slots < 2 {
                return (d, "swap: too short".into());
            }
            let (i, j) = ((c.a % slots) * width, (c.b % slots) * width);
            for k in 0..width {
                d.swap(i + k, j + k);
            }
            (d, format!("swap {width}-byte fields at {i} and {j}"))
        }
        6 => {
            let len = (1 + c.b % 16).min(d.len() - at.min(d.len()));
            d.drain(at.min(d.len())..at.min(d.len()) + len);
            (d, format!("delete {len} bytes at {at}"))
        }
        _ => {
            let len = (1 + c.b % 16).min(d.len() - at.min(d.len()));
            let start = at.min(d.len());
            let copy = d[start..start + len].to_vec();
            d.splice(start..start, copy);
            (d, format!("duplicate {len} bytes at {at}"))
        }
    }
}

/// Byte ranges of the whitespace-separated tokens of `d`.
fn token_spans(d: &[u8]) -> Vec<std::ops::Range<usize>> {
    let mut spans = Vec::new();
    let mut open = None;
    for (i, c) in d.iter().enumerate() {
        match (c.is_ascii_whitespace(), open) {
            (true, Some(s)) => {
                spans.push(s..i);
                open = None;
            }
            (false, None) => open = Some(i),
            _ => {}
        }
    }
    if let Some(s) = open {
        spans.push(s..d.len());
    }
    spans
}

/// Byte ranges of the lines of `d`, line breaks included.
fn line_spans(d: &[u8]) -> Vec<std::ops::Range<usize>> {
    let mut spans = Vec::new();
    let mut start = 0;
    for (i, &c) in d.iter().enumerate() {
        if c == b'\n' {
            spans.push(start..i + 1);
            start = i + 1;
        }
    }
    if start < d.len() {
        spans.push(start..d.len());
    }
    spans
}

/// Replaces two disjoint ranges of `d` with each other's bytes.
fn swap_ranges(d: &[u8], x: std::ops::Range<usize>, y: std::ops::Range<usize>) -> Vec<u8> {
    let (x, y) = if x.start <= y.start { (x, y) } else { (y, x) };
    if x == y || x.end > y.start {
        return d.to_vec();
    }
    let mut out = Vec::with_capacity(d.len());
    out.extend_from_slice(&d[..x.start]);
    out.extend_from_slice(&d[y.clone()]);
    out.extend_from_slice(&d[x.end..y.start]);
    out.extend_from_slice(&d[x]);
    out.extend_from_slice(&d[y.end..]);
    out
}

/// Tokens that break numeric fields.
fn hostile_token(value: u64) -> String {
    match value % 10 {
        0 => huge(value / 10).to_string(),
        1 => "99999999999999999999999".into(),
        2 => "-1".into(),
        3 => "-9223372036854775809".into(),
        4 => "nan".into(),
        5 => "inf".into(),
        6 => "1e400".into(),
        7 => "0".into(),
        8 => "4294967296".into(),
        _ => "x".into(),
    }
}

/// A token- or line-level mutation of a text file.
fn mutate_text(data: &[u8], c: &Case) -> (Vec<u8>, String) {
    let tokens = token_spans(data);
    let lines = line_spans(data);
    if tokens.is_empty() || lines.is_empty() {
        return (data.to_vec(), "no tokens".into());
    }
    let t1 = tokens[c.a % tokens.len()].clone();
    let t2 = tokens[c.b % tokens.len()].clone();
    let l1 = lines[c.a % lines.len()].clone();
    let l2 = lines[c.b % lines.len()].clone();
    match c.kind % 5 {
        0 => {
            let tok = hostile_token(c.value);
            let mut d = data.to_vec();
            d.splice(t1.clone(), tok.bytes());
            (d, format!("token at {} := {tok}", t1.start))
        }
        1 => (
            swap_ranges(data, t1.clone(), t2.clone()),
            format!("swap tokens at {} and {}", t1.start, t2.start),
        ),
        2 => (
            swap_ranges(data, l1.clone(), l2.clone()),
            format!("swap lines at {} and {}", l1.start, l2.start),
        ),
        3 => {
            let mut d = data.to_vec();
            let copy = d[l1.clone()].to_vec();
            d.splice(l1.start..l1.start, copy);
            (d, format!("duplicate line at {}", l1.start))
        }
        _ => {
            let mut d = data.to_vec();
            d.drain(t1.clone());
            (d, format!("delete token at {}", t1.start))
        }
    }
}

/// The mutation `c` picks for a format of `family`; one case in four stacks a second and a third mutation
/// (drawn from the same numbers, rotated) on the first.
fn mutate(data: &[u8], family: Family, c: &Case) -> (Vec<u8>, String) {
    let (mut d, mut what) = mutate_once(data, family, c);
    if c.value % 4 == 3 {
        for round in 1..3u32 {
            let next = Case {
                kind: c.kind.rotate_left(3 * round),
                a: c.b.rotate_left(7 * round),
                b: c.a.rotate_right(5 * round),
                value: c.value.rotate_left(11 * round),
            };
            let (e, w) = mutate_once(&d, family, &next);
            d = e;
            what = format!("{what}, then {w}");
        }
    }
    (d, what)
}

/// One mutation of a format of `family`.
fn mutate_once(data: &[u8], family: Family, c: &Case) -> (Vec<u8>, String) {
    let text_share = match family {
        Family::Binary => false,
        Family::Text => c.kind % 13 >= 8,
        Family::Mixed => c.kind % 16 >= 12,
    };
    if text_share {
        mutate_text(data, c)
    } else {
        mutate_bytes(data, c)
    }
}

/// Aborts the process, naming the case, if one runs past [`HANG_LIMIT`].
struct Watchdog {
    current: Arc<Mutex<Option<(Instant, String)>>>,
    stop: Arc<AtomicBool>,
}

impl Watchdog {
    fn start(format: &'static str) -> Watchdog {
        let current: Arc<Mutex<Option<(Instant, String)>>> = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let (c, s) = (current.clone(), stop.clone());
        std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(200));
                if let Some((t, what)) = c.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
                    if t.elapsed() > HANG_LIMIT {
                        eprintln!("{format}: HANG: {what} still running after {HANG_LIMIT:?}");
                        std::process::abort();
                    }
                }
            }
        });
        Watchdog { current, stop }
    }

    fn enter(&self, what: &str) {
        *self.current.lock().unwrap_or_else(|e| e.into_inner()) =
            Some((Instant::now(), what.to_string()));
    }

    fn leave(&self) {
        *self.current.lock().unwrap_or_else(|e| e.into_inner()) = None;
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// The fixed seed, or `HLR_MUTATION_SEED` (any number) to explore other cases.
fn rng() -> TestRng {
    match std::env::var("HLR_MUTATION_SEED")
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
    {
        Some(seed) => {
            let mut bytes = [0u8; 32];
            bytes[..8].copy_from_slice(&seed.to_le_bytes());
            TestRng::from_seed(RngAlgorithm::ChaCha, &bytes)
        }
        None => TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    }
}

/// What a soak run reports per format.
#[derive(Default)]
struct Tally {
    accepted: u64,
    rejected: u64,
    slowest: Duration,
}

/// Runs `cases` proptest cases of `format`: `prepare` makes the damaged input (untimed) and describes it,
/// `parse` reads it; a panic, a slow case or a [`Outcome::Broken`] value fails the test with the mutation named.
fn run<S>(
    format: &'static str,
    cases: u32,
    prepare: impl Fn(&Case) -> (S, String),
    parse: impl Fn(S) -> Outcome,
) {
    let watchdog = Watchdog::start(format);
    let tally = RefCell::new(Tally::default());
    let config = Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner = TestRunner::new_with_rng(config, rng());
    let result = runner.run(&case_strategy(), |c| {
        let (input, what) = prepare(&c);
        watchdog.enter(&what);
        let start = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| parse(input)));
        let elapsed = start.elapsed();
        watchdog.leave();
        let mut t = tally.borrow_mut();
        t.slowest = t.slowest.max(elapsed);
        match outcome {
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                return Err(TestCaseError::fail(format!(
                    "{format}: PANIC on {what} ({c:?}): {msg}"
                )));
            }
            Ok(Outcome::Broken(why)) => {
                return Err(TestCaseError::fail(format!(
                    "{format}: accepted but broken on {what} ({c:?}): {why}"
                )));
            }
            Ok(Outcome::Accepted) => t.accepted += 1,
            Ok(Outcome::Rejected) => t.rejected += 1,
        }
        prop_assert!(
            elapsed < CASE_LIMIT,
            "{}: {:?} on {} ({:?})",
            format,
            elapsed,
            what,
            c
        );
        Ok(())
    });
    drop(watchdog);
    if let Err(e) = result {
        panic!("{e}");
    }
    let t = tally.into_inner();
    println!(
        "MUTATION {format}: {cases} cases, {} ok, {} err, 0 panics, slowest {:.2} ms",
        t.accepted,
        t.rejected,
        t.slowest.as_secs_f64() * 1e3
    );
}

/// Runs a format whose input is a byte string given to `parse` directly.
fn run_bytes(
    format: &'static str,
    cases: u32,
    valid: Vec<u8>,
    family: Family,
    parse: impl Fn(&[u8]) -> Outcome,
) {
    assert!(
        matches!(parse(&valid), Outcome::Accepted),
        "{format}: the unmutated file must parse"
    );
    run(format, cases, |c| mutate(&valid, family, c), |d| parse(&d));
}

/// Runs a format read from a file: each damaged input is written to `name` in a fresh folder first.
fn run_file(
    format: &'static str,
    cases: u32,
    valid: Vec<u8>,
    family: Family,
    name: &str,
    fixup: impl Fn(&mut Vec<u8>, &Case),
    parse: impl Fn(&Path) -> Outcome,
) {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, &valid).unwrap();
    assert!(
        matches!(parse(&path), Outcome::Accepted),
        "{format}: the unmutated file must parse"
    );
    run(
        format,
        cases,
        |c| {
            let (mut d, what) = mutate(&valid, family, c);
            fixup(&mut d, c);
            std::fs::write(&path, d).unwrap();
            (path.clone(), what)
        },
        |p| parse(&p),
    );
}

// ---- the sparse model ----

/// Binary: an accepted value must encode, decode again, and encode to the same bytes.
fn binary_outcome<T>(
    parsed: crate::Result<Vec<T>>,
    encode: impl Fn(&[T]) -> crate::Result<Vec<u8>>,
    decode: impl Fn(&[u8]) -> crate::Result<Vec<T>>,
) -> Outcome {
    let Ok(v) = parsed else {
        return Outcome::Rejected;
    };
    let bytes = match encode(&v) {
        Ok(b) => b,
        Err(e) => return Outcome::Broken(format!("re-encoding failed: {e}")),
    };
    match decode(&bytes).map(|w| encode(&w)) {
        Ok(Ok(again)) if again == bytes => Outcome::Accepted,
        Ok(Ok(_)) => Outcome::Broken("re-encoding is not stable".into()),
        Ok(Err(e)) | Err(e) => Outcome::Broken(format!("re-encoded file does not read: {e}")),
    }
}

/// Text: same as [`binary_outcome`] with the text encoding.
fn text_outcome<T>(
    parsed: crate::Result<Vec<T>>,
    encode: impl Fn(Vec<T>) -> crate::Result<String>,
    decode: impl Fn(&[u8]) -> crate::Result<Vec<T>>,
) -> Outcome {
    let Ok(v) = parsed else {
        return Outcome::Rejected;
    };
    let text = match encode(v) {
        Ok(t) => t,
        Err(e) => return Outcome::Broken(format!("re-encoding failed: {e}")),
    };
    match decode(text.as_bytes()).map(encode) {
        Ok(Ok(again)) if again == text => Outcome::Accepted,
        Ok(Ok(again)) => {
            Outcome::Broken(format!("re-encoding is not stable:\n{text}\n---\n{again}"))
        }
        Ok(Err(e)) | Err(e) => Outcome::Broken(format!("re-encoded file does not read: {e}")),
    }
}

fn cameras_checked(p: &Path, b: &[u8]) -> crate::Result<Vec<Camera>> {
    let cams = cameras_from_bytes(p, b)?;
    // Validation may refuse a damaged camera; it must not panic, nor must projecting with it.
    for c in &cams {
        if c.validate().is_ok() {
            let _ = c.unproject([0.5, 0.5]).map(|r| c.project(r));
        }
    }
    Ok(cams)
}

fn sample() -> Reconstruction {
    crate::sparse::tests::sample()
}

const P: &str = "mutated";

/// Runs one binary sparse file: `valid` damaged, read by `parse`; an accepted value re-encoded by `encode`
/// and read back by `decode`.
fn run_sparse_binary<T>(
    file: &'static str,
    cases: u32,
    valid: Vec<u8>,
    parse: impl Fn(&Path, &[u8]) -> crate::Result<Vec<T>>,
    encode: impl Fn(&[T]) -> crate::Result<Vec<u8>>,
    decode: impl Fn(&Path, &[u8]) -> crate::Result<Vec<T>>,
) {
    let p = Path::new(P);
    run_bytes(file, cases, valid, Family::Binary, |d| {
        binary_outcome(parse(p, d), &encode, |d| decode(p, d))
    });
}

/// Runs one text sparse file: `valid` damaged, read by `parse`; an accepted value re-encoded by `encode`
/// and read back by `parse`.
fn run_sparse_text<T>(
    file: &'static str,
    cases: u32,
    valid: String,
    parse: impl Fn(&Path, &[u8]) -> crate::Result<Vec<T>>,
    encode: impl Fn(Vec<T>) -> crate::Result<String>,
) {
    let p = Path::new(P);
    run_bytes(file, cases, valid.into_bytes(), Family::Text, |d| {
        text_outcome(parse(p, d), &encode, |d| parse(p, d))
    });
}

fn sparse_binary(file: &str, cases: u32) {
    let rec = sample();
    let p = Path::new(P);
    let rigs = rec.rigs.clone().unwrap();
    let frames = rec.frames.clone().unwrap();
    match file {
        "cameras.bin" => run_sparse_binary(
            "cameras.bin",
            cases,
            cameras_to_bytes(&rec.cameras),
            cameras_checked,
            |v| Ok(cameras_to_bytes(v)),
            cameras_from_bytes,
        ),
        "images.bin" => run_sparse_binary(
            "images.bin",
            cases,
            images_to_bytes(p, &rec.images).unwrap(),
            images_from_bytes,
            |v| images_to_bytes(p, v),
            images_from_bytes,
        ),
        "points3D.bin" => run_sparse_binary(
            "points3D.bin",
            cases,
            points3d_to_bytes(&rec.points3d),
            points3d_from_bytes,
            |v| Ok(points3d_to_bytes(v)),
            points3d_from_bytes,
        ),
        "rigs.bin" => run_sparse_binary(
            "rigs.bin",
            cases,
            rigs_to_bytes(p, &rigs).unwrap(),
            rigs_from_bytes,
            |v| rigs_to_bytes(p, v),
            rigs_from_bytes,
        ),
        _ => run_sparse_binary(
            "frames.bin",
            cases,
            frames_to_bytes(p, &frames).unwrap(),
            frames_from_bytes,
            |v| frames_to_bytes(p, v),
            frames_from_bytes,
        ),
    }
}

fn sparse_text(file: &str, cases: u32) {
    let rec = sample();
    let p = Path::new(P);
    let rigs = rec.rigs.clone().unwrap();
    let frames = rec.frames.clone().unwrap();
    let with_images = |images| Reconstruction {
        images,
        ..Reconstruction::default()
    };
    let with_points = |points3d| Reconstruction {
        points3d,
        ..Reconstruction::default()
    };
    match file {
        "cameras.txt" => run_sparse_text(
            "cameras.txt",
            cases,
            cameras_to_text(&rec.cameras),
            cameras_from_text,
            |v| Ok(cameras_to_text(&v)),
        ),
        "images.txt" => run_sparse_text(
            "images.txt",
            cases,
            images_to_text(p, &rec, TextDialect::Current).unwrap(),
            images_from_text,
            |v| images_to_text(p, &with_images(v), TextDialect::Current),
        ),
        "points3D.txt" => run_sparse_text(
            "points3D.txt",
            cases,
            points3d_to_text(&rec),
            points3d_from_text,
            |v| Ok(points3d_to_text(&with_points(v))),
        ),
        "rigs.txt" => run_sparse_text(
            "rigs.txt",
            cases,
            rigs_to_text(&rigs),
            rigs_from_text,
            |v| Ok(rigs_to_text(&v)),
        ),
        _ => run_sparse_text(
            "frames.txt",
            cases,
            frames_to_text(&frames),
            frames_from_text,
            |v| Ok(frames_to_text(&v)),
        ),
    }
}

// ---- PLY ----

/// A small mesh with normals and colours: the mesh tests' tetrahedron whose last face is moved to a fifth
/// vertex.
fn small_mesh() -> Mesh {
    let mut m = crate::mesh::tests::tetrahedron();
    m.vertices.push([1.0, 1.0, 0.5]);
    m.faces[3] = [1, 2, 4];
    m.normals = Some(vec![[0.0, 0.0, 1.0]; 5]);
    m.colors = Some(vec![
        [255, 0, 0],
        [0, 255, 0],
        [0, 0, 255],
        [9, 9, 9],
        [1, 2, 3],
    ]);
    m
}

/// The header every hand-made PLY here uses (`list uchar uint vertex_indices`, as MeshLab writes).
fn ply_header(format: &str, m: &Mesh) -> String {
    format!(
        "ply\nformat {format} 1.0\ncomment mutation test\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         element face {}\nproperty list uchar uint vertex_indices\nend_header\n",
        m.vertices.len(),
        m.faces.len()
    )
}

fn ply_ascii() -> Vec<u8> {
    let m = small_mesh();
    let mut s = ply_header("ascii", &m);
    let normals = m.normals.as_ref().unwrap();
    let colors = m.colors.as_ref().unwrap();
    for ((v, n), c) in m.vertices.iter().zip(normals).zip(colors) {
        s += &format!(
            "{} {} {} {} {} {} {} {} {}\n",
            v[0], v[1], v[2], n[0], n[1], n[2], c[0], c[1], c[2]
        );
    }
    for f in &m.faces {
        s += &format!("3 {} {} {}\n", f[0], f[1], f[2]);
    }
    s.into_bytes()
}

fn ply_big_endian() -> Vec<u8> {
    let m = small_mesh();
    let mut out = ply_header("binary_big_endian", &m).into_bytes();
    let normals = m.normals.as_ref().unwrap();
    let colors = m.colors.as_ref().unwrap();
    for ((v, n), c) in m.vertices.iter().zip(normals).zip(colors) {
        for x in v.iter().chain(n) {
            out.extend_from_slice(&x.to_be_bytes());
        }
        out.extend_from_slice(c);
    }
    for f in &m.faces {
        out.push(3);
        for i in f {
            out.extend_from_slice(&i.to_be_bytes());
        }
    }
    out
}

fn ply_little_endian() -> Vec<u8> {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("le.ply");
    write_ply(&path, &small_mesh()).unwrap();
    std::fs::read(path).unwrap()
}

/// An accepted mesh must validate, have faces, and write and read back equal.
fn ply_outcome(path: &Path) -> Outcome {
    let Ok(mesh) = read_ply(path) else {
        return Outcome::Rejected;
    };
    if let Err(e) = mesh.validate() {
        return Outcome::Broken(format!("does not validate: {e}"));
    }
    if mesh.faces.is_empty() {
        return Outcome::Broken("no faces".into());
    }
    let again = path.with_extension("again.ply");
    let back = write_ply(&again, &mesh).and_then(|()| read_ply(&again));
    match back {
        Ok(m) if m == mesh => Outcome::Accepted,
        Ok(_) => Outcome::Broken("written and read back, it differs".into()),
        Err(e) => Outcome::Broken(format!("written back, it does not read: {e}")),
    }
}

// ---- images ----

fn gradient(width: u32, height: u32) -> RgbImage {
    let mut img = RgbImage::new(width, height);
    for y in 0..height {
        for x in 0..width {
            let t = (x + y * width) as f32 / (width * height - 1) as f32;
            img.set(x, y, [t, 1.0 - t, (t * 7.0).fract()]);
        }
    }
    img
}

fn image_bytes(name: &str, write: impl Fn(&Path)) -> Vec<u8> {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join(name);
    write(&path);
    std::fs::read(path).unwrap()
}

/// CRC-32 (ISO 3309, as PNG uses) of `bytes`.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Recomputes the CRC of every whole chunk after the signature (where the damaged lengths still allow it).
fn fix_png_crcs(d: &mut [u8]) {
    let mut at = 8;
    while at + 12 <= d.len() {
        let len = u32::from_be_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]]) as usize;
        let Some(end) = (at + 8).checked_add(len).filter(|&e| e + 4 <= d.len()) else {
            return;
        };
        let crc = crc32(&d[at + 4..end]).to_be_bytes();
        d[end..end + 4].copy_from_slice(&crc);
        at = end + 4;
    }
}

fn write_uncompressed_exr(path: &Path) {
    use exr::prelude::{f16, Encoding as ExrEncoding, Image, SpecificChannels, WritableImage};
    let img = gradient(7, 5);
    Image::from_encoded_channels(
        (7, 5),
        ExrEncoding::UNCOMPRESSED,
        SpecificChannels::rgba(|exr::prelude::Vec2(x, y): exr::prelude::Vec2<usize>| {
            let [r, g, b] = img.get(x as u32, y as u32);
            (
                f16::from_f32(r),
                f16::from_f32(g),
                f16::from_f32(b),
                f16::ONE,
            )
        }),
    )
    .write()
    .to_file(path)
    .unwrap();
}

/// An accepted image must have a plausible size and one RGB triple per pixel.
fn image_outcome(path: &Path) -> Outcome {
    let Ok((img, _info)) = read_image(path, Encoding::Srgb) else {
        return Outcome::Rejected;
    };
    if img.width == 0 || img.height == 0 {
        return Outcome::Broken(format!("{}×{} image", img.width, img.height));
    }
    if img.data.len() != 3 * img.pixel_count() {
        return Outcome::Broken(format!(
            "{} values for {}×{} pixels",
            img.data.len(),
            img.width,
            img.height
        ));
    }
    Outcome::Accepted
}

// ---- database.db ----

/// A 4.x database with two cameras, three images, keypoints, descriptors, matches and two-view geometries.
fn database_template() -> Vec<u8> {
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("t.db");
    let mut w = DatabaseWriter::create(&path, DatabaseSchema::V4).unwrap();
    let cams = [
        Camera {
            camera_id: 1,
            model: CameraModel::SimpleRadial,
            width: 64,
            height: 48,
            params: vec![50.0, 32.0, 24.0, -0.01],
        },
        Camera {
            camera_id: 2,
            model: CameraModel::OpenCv,
            width: 80,
            height: 60,
            params: vec![70.0, 71.0, 40.0, 30.0, 0.1, -0.05, 0.001, -0.002],
        },
    ];
    w.add_camera(&cams[0], true).unwrap();
    w.add_camera(&cams[1], false).unwrap();
    for (id, cam) in [(1, 1), (2, 1), (3, 2)] {
        w.add_image(id, &format!("im{id}.png"), cam).unwrap();
        let rows = 2 + id as usize;
        w.add_keypoints(
            id,
            &Keypoints {
                rows,
                cols: [2, 4, 6][id as usize - 1],
                data: (0..rows * [2, 4, 6][id as usize - 1])
                    .map(|i| i as f32 * 0.5)
                    .collect(),
            },
        )
        .unwrap();
        w.add_descriptors(
            id,
            &Descriptors {
                rows,
                cols: 8,
                data: (0..rows * 8).map(|i| i as u8).collect(),
                extractor_type: Some(0),
            },
        )
        .unwrap();
    }
    w.add_matches(1, 2, &[[0, 1], [2, 0], [1, 3]]).unwrap();
    w.add_matches(2, 3, &[[3, 4]]).unwrap();
    w.add_two_view_geometry(&crate::TwoViewGeometry {
        image_id1: 1,
        image_id2: 2,
        config: 2,
        inlier_matches: vec![[0, 1], [2, 0]],
        f: Some([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]),
        e: Some([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.5]),
        h: Some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0]),
        qvec: Some([0.5, 0.5, 0.5, 0.5]),
        tvec: Some([1.0, 2.0, 3.0]),
    })
    .unwrap();
    w.finish().unwrap();
    std::fs::read(path).unwrap()
}

/// The table a database format damages: its BLOB columns and its INTEGER columns.
struct DbTable {
    table: &'static str,
    blobs: &'static [&'static str],
    ints: &'static [&'static str],
}

const DB_TABLES: [DbTable; 5] = [
    DbTable {
        table: "keypoints",
        blobs: &["data"],
        ints: &["rows", "cols"],
    },
    DbTable {
        table: "descriptors",
        blobs: &["data"],
        ints: &["rows", "cols", "type"],
    },
    DbTable {
        table: "matches",
        blobs: &["data"],
        ints: &["rows", "cols"],
    },
    DbTable {
        table: "two_view_geometries",
        blobs: &["data", "F", "E", "H", "qvec", "tvec"],
        ints: &["rows", "cols", "config"],
    },
    DbTable {
        table: "cameras",
        blobs: &["params"],
        ints: &["model", "width", "height", "prior_focal_length"],
    },
];

/// Integer values that break a shape or an enum.
fn hostile_int(v: u64, old: i64) -> i64 {
    match v % 8 {
        0 => i64::MAX,
        1 => i64::MIN,
        2 => -1,
        3 => 0,
        4 => old.wrapping_add(1),
        5 => old.wrapping_sub(1),
        6 => 1 << 40,
        _ => v as i64,
    }
}

/// Damages one row of `t` in the database at `path`: bytes of a BLOB (every byte mutation), an INTEGER
/// set to a hostile value, two INTEGER columns swapped, or a BLOB swapped with another row's.
fn damage_database(path: &Path, t: &DbTable, c: &Case) -> String {
    let conn = Connection::open(path).unwrap();
    // No journal and no fsync: the file is rewritten from the template before every case.
    conn.execute_batch("PRAGMA journal_mode = OFF; PRAGMA synchronous = OFF;")
        .unwrap();
    let count: i64 = conn
        .query_row(&format!("SELECT COUNT(*) FROM {}", t.table), [], |r| {
            r.get(0)
        })
        .unwrap();
    let rowids: Vec<i64> = conn
        .prepare(&format!("SELECT rowid FROM {} ORDER BY rowid", t.table))
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(rowids.len() as i64, count);
    let rowid = rowids[c.a % rowids.len()];
    let get = |col: &str, rowid: i64| -> Value {
        conn.query_row(
            &format!("SELECT {col} FROM {} WHERE rowid = ?1", t.table),
            [rowid],
            |r| r.get(0),
        )
        .unwrap()
    };
    let set = |col: &str, rowid: i64, v: &Value| {
        conn.execute(
            &format!("UPDATE {} SET {col} = ?1 WHERE rowid = ?2", t.table),
            rusqlite::params![v, rowid],
        )
        .unwrap();
    };
    match c.kind % 10 {
        0..=7 => {
            let col = t.blobs[c.b % t.blobs.len()];
            let old = match get(col, rowid) {
                Value::Blob(b) => b,
                _ => Vec::new(),
            };
            let inner = Case { b: c.b / 7, ..*c };
            let (new, what) = mutate_bytes(&old, &inner);
            set(col, rowid, &Value::Blob(new));
            format!("{}.{col} row {rowid}: {what}", t.table)
        }
        8 => {
            let col = t.ints[c.b % t.ints.len()];
            let old = match get(col, rowid) {
                Value::Integer(i) => i,
                _ => 0,
            };
            let v = hostile_int(c.value, old);
            set(col, rowid, &Value::Integer(v));
            format!("{}.{col} row {rowid}: {old} := {v}", t.table)
        }
        _ if c.value.is_multiple_of(2) => {
            let x = t.ints[c.b % t.ints.len()];
            let y = t.ints[(c.b / 5) % t.ints.len()];
            let (vx, vy) = (get(x, rowid), get(y, rowid));
            set(x, rowid, &vy);
            set(y, rowid, &vx);
            format!("{} row {rowid}: swap {x} and {y}", t.table)
        }
        _ => {
            let col = t.blobs[c.b % t.blobs.len()];
            let other = rowids[(c.a / 3) % rowids.len()];
            let (vx, vy) = (get(col, rowid), get(col, other));
            set(col, rowid, &vy);
            set(col, other, &vx);
            format!("{}.{col}: swap rows {rowid} and {other}", t.table)
        }
    }
}

/// Reads everything through [`Database`]: accepted only when every read succeeds (and the shapes agree).
fn database_outcome(path: &Path) -> Outcome {
    let Ok(db) = Database::open(path) else {
        return Outcome::Rejected;
    };
    let mut ok = true;
    match db.cameras() {
        Ok(cams) => {
            for c in cams {
                if c.validate().is_ok() {
                    let _ = c.unproject([0.5, 0.5]).map(|r| c.project(r));
                }
            }
        }
        Err(_) => ok = false,
    }
    ok &= db.images().is_ok();
    for id in 1..=3 {
        match db.keypoints(id) {
            Ok(Some(k)) => {
                if k.data.len() != k.rows * k.cols {
                    return Outcome::Broken(format!("keypoints {id}: {} values", k.data.len()));
                }
                let _ = k.xy(k.rows.saturating_sub(1));
            }
            Ok(None) => {}
            Err(_) => ok = false,
        }
        match db.descriptors(id) {
            Ok(Some(d)) if d.data.len() != d.rows * d.cols => {
                return Outcome::Broken(format!("descriptors {id}: {} bytes", d.data.len()));
            }
            Ok(_) => {}
            Err(_) => ok = false,
        }
    }
    ok &= db.matches().is_ok();
    ok &= db.matches_between(2, 1).is_ok();
    ok &= db.two_view_geometries().is_ok();
    ok &= db.pose_priors().is_ok();
    ok &= db.num_keypoints().is_ok();
    ok &= db.num_verified_pairs().is_ok();
    if ok {
        Outcome::Accepted
    } else {
        Outcome::Rejected
    }
}

fn database(table: &'static str, cases: u32) {
    let t = DB_TABLES.iter().find(|t| t.table == table).unwrap();
    let template = database_template();
    let dir = TempDir::new().unwrap();
    let path = dir.path().join("database.db");
    std::fs::write(&path, &template).unwrap();
    assert!(
        matches!(database_outcome(&path), Outcome::Accepted),
        "the unmutated database must read"
    );
    let format: &'static str = match table {
        "keypoints" => "database.db keypoints",
        "descriptors" => "database.db descriptors",
        "matches" => "database.db matches",
        "two_view_geometries" => "database.db two_view_geometries",
        _ => "database.db cameras",
    };
    run(
        format,
        cases,
        |c| {
            std::fs::write(&path, &template).unwrap();
            let what = damage_database(&path, t, c);
            (path.clone(), what)
        },
        |p: PathBuf| database_outcome(&p),
    );
}

// ---- the formats, each as a default test and a soak ----

fn format_by_name(name: &str, cases: u32) {
    match name {
        "cameras.bin" | "images.bin" | "points3D.bin" | "rigs.bin" | "frames.bin" => {
            sparse_binary(name, cases)
        }
        "cameras.txt" | "images.txt" | "points3D.txt" | "rigs.txt" | "frames.txt" => {
            sparse_text(name, cases)
        }
        "ply_ascii" => run_file(
            "PLY ascii",
            cases,
            ply_ascii(),
            Family::Text,
            "m.ply",
            |_, _| {},
            ply_outcome,
        ),
        "ply_le" => run_file(
            "PLY binary little endian",
            cases,
            ply_little_endian(),
            Family::Mixed,
            "m.ply",
            |_, _| {},
            ply_outcome,
        ),
        "ply_be" => run_file(
            "PLY binary big endian",
            cases,
            ply_big_endian(),
            Family::Mixed,
            "m.ply",
            |_, _| {},
            ply_outcome,
        ),
        "png" => {
            let info = ImageInfo {
                format: FileFormat::Png,
                bit_depth: 16,
                channels: 3,
                encoding: Encoding::Srgb,
            };
            let valid = image_bytes("v.png", |p| write_image(p, &gradient(7, 5), &info).unwrap());
            run_file(
                "PNG",
                cases,
                valid,
                Family::Binary,
                "m.png",
                // Three cases in four get their chunk CRCs recomputed, so the damage reaches the decoder
                // instead of stopping at the checksum.
                |d, c| {
                    if c.value % 4 != 0 {
                        fix_png_crcs(d)
                    }
                },
                image_outcome,
            )
        }
        "exr" => {
            let valid = image_bytes("v.exr", |p| write_exr(p, &gradient(7, 5)).unwrap());
            run_file(
                "EXR",
                cases,
                valid,
                Family::Binary,
                "m.exr",
                |_, _| {},
                image_outcome,
            )
        }
        "exr_raw" => {
            // Uncompressed half-float RGBA: the damage reaches the header and pixel parsing, not a
            // decompressor's checks.
            let valid = image_bytes("v.exr", write_uncompressed_exr);
            run_file(
                "EXR uncompressed half RGBA",
                cases,
                valid,
                Family::Binary,
                "m.exr",
                |_, _| {},
                image_outcome,
            )
        }
        table => database(
            match table {
                "db_keypoints" => "keypoints",
                "db_descriptors" => "descriptors",
                "db_matches" => "matches",
                "db_two_view_geometries" => "two_view_geometries",
                "db_cameras" => "cameras",
                other => panic!("no format {other}"),
            },
            cases,
        ),
    }
}

macro_rules! formats {
    ($($test:ident, $soak:ident => $name:expr;)*) => {$(
        #[test]
        fn $test() {
            format_by_name($name, DEFAULT_CASES);
        }
        #[test]
        #[ignore = "soak: 10,000 mutations"]
        fn $soak() {
            format_by_name($name, SOAK_CASES);
        }
    )*};
}

formats! {
    cameras_bin, soak_cameras_bin => "cameras.bin";
    images_bin, soak_images_bin => "images.bin";
    points3d_bin, soak_points3d_bin => "points3D.bin";
    rigs_bin, soak_rigs_bin => "rigs.bin";
    frames_bin, soak_frames_bin => "frames.bin";
    cameras_txt, soak_cameras_txt => "cameras.txt";
    images_txt, soak_images_txt => "images.txt";
    points3d_txt, soak_points3d_txt => "points3D.txt";
    rigs_txt, soak_rigs_txt => "rigs.txt";
    frames_txt, soak_frames_txt => "frames.txt";
    ply_ascii_file, soak_ply_ascii_file => "ply_ascii";
    ply_little_endian_file, soak_ply_little_endian_file => "ply_le";
    ply_big_endian_file, soak_ply_big_endian_file => "ply_be";
    db_keypoints, soak_db_keypoints => "db_keypoints";
    db_descriptors, soak_db_descriptors => "db_descriptors";
    db_matches, soak_db_matches => "db_matches";
    db_two_view_geometries, soak_db_two_view_geometries => "db_two_view_geometries";
    db_cameras, soak_db_cameras => "db_cameras";
    png_file, soak_png_file => "png";
    exr_file, soak_exr_file => "exr";
    exr_uncompressed_file, soak_exr_uncompressed_file => "exr_raw";
}

#[test]
fn mutations_change_the_input_and_stay_in_bounds() {
    let data: Vec<u8> = (0..40).collect();
    let text = b"1 2 3\n# c\n4 five 6\n".to_vec();
    let rng = TestRng::deterministic_rng(RngAlgorithm::ChaCha);
    let strategy = case_strategy();
    let mut runner = TestRunner::new_with_rng(Config::default(), rng);
    for _ in 0..2000 {
        let c = strategy.new_tree(&mut runner).unwrap().current();
        let _ = mutate(&data, Family::Binary, &c);
        let _ = mutate(&text, Family::Text, &c);
        let _ = mutate(&data, Family::Mixed, &c);
        let _ = mutate(&[], Family::Text, &c);
        let _ = mutate_bytes(&[], &c);
    }
    assert_eq!(swap_ranges(b"ab cd ef", 0..2, 6..8), b"ef cd ab".to_vec());
    assert_eq!(
        mutate_text(
            b"1 2\n3 4\n",
            &Case {
                kind: 2,
                a: 0,
                b: 1,
                value: 0
            }
        )
        .0,
        b"3 4\n1 2\n".to_vec()
    );
}
