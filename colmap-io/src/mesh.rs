//! Triangle meshes in PLY files: the surface `hlr` renders every view against.
//!
//! COLMAP's meshers write PLY: `poisson_mesher` through the bundled PoissonRecon (its `Ply.inl` names the face
//! list `vertex_indices`; vertices carry `float x y z`, plus `uchar red green blue` when colour is asked for and
//! a `float value` density when trimming is on), and `delaunay_mesher` through `WriteBinaryPlyMesh` in
//! `src/colmap/util/ply.cc` (`format binary_little_endian 1.0`, `float x y z`, `list uchar int vertex_index`).
//! Other tools (MeshLab, Blender, Open3D) add normals, doubles, other list types and polygons, so
//! [`read_ply`] accepts all of these, through the `ply-rs-bw` parser:
//!
//! - ascii, binary little endian and binary big endian;
//! - vertex `x y z` of any numeric type (float and double in practice), stored as `f32`;
//! - optional normals `nx ny nz` (all three or none);
//! - optional colour under the names COLMAP's own reader accepts (`red`/`r`/`diffuse_red`, and so on): `uchar`
//!   as is, `ushort` scaled by 255/65535, `float`/`double` in 0..1 scaled by 255 (clamped; NaN → 0), all
//!   rounded to nearest; other colour types are an error, since their scale is a guess;
//! - the face list as `vertex_indices` or `vertex_index`, with any integer count type and index type;
//!   polygons are fan-triangulated (`v0 v1 v2`, `v0 v2 v3`, ...), which keeps their winding;
//! - any other element (`edge`, `material`, ...) and property is read past and dropped.
//!
//! Everything that could make later stages fail or lie is an error naming the file: no faces (a point cloud
//! such as `fused.ply` is not a surface), a face with fewer than three vertices, a negative or out-of-range
//! index, a NaN or infinite coordinate or normal. Before the payload is parsed, every element count in the
//! header is checked against the bytes that follow the header (a binary record is at least the sum of its
//! scalar sizes, an ascii one two bytes per value), so a tiny file claiming 2^40 vertices fails at once.
//! (`ply-rs-bw` caps its own preallocation at 65 536 records, but it would still loop over the claimed count.)

use std::fs::File;
use std::io::{BufReader, BufWriter, Seek, Write};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{ElementDef, Encoding, Header, PropertyAccess, PropertyType, ScalarType};

use crate::error::{Error, Result};

/// A triangle mesh: vertex positions, optional per-vertex normals and colours, and triangles.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    /// Vertex positions in world coordinates (the sparse model's frame).
    pub vertices: Vec<[f32; 3]>,
    /// Per-vertex normals as stored in the file (not necessarily unit length), if it had `nx ny nz`.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Per-vertex colours as stored in the file (sRGB-encoded 8-bit), if it had them.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Triangles as vertex indices; counter-clockwise seen from the side the face normal points to.
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// Checks what every consumer relies on; the message names the first offending vertex or face.
    ///
    /// All coordinates finite, every face index below the vertex count, normals and colours (when present) one
    /// per vertex, normals finite. An empty face list is allowed here (a mesh being built); [`read_ply`]
    /// rejects it separately.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let n = self.vertices.len();
        if n as u64 > 1u64 << 32 {
            return Err(format!(
                "{n} vertices: face indices are 32-bit, at most 2^32 vertices"
            ));
        }
        if let Some((i, v)) = self
            .vertices
            .iter()
            .enumerate()
            .find(|(_, v)| !v.iter().all(|c| c.is_finite()))
        {
            return Err(format!("vertex {i} has a non-finite coordinate {v:?}"));
        }
        if let Some(normals) = &self.normals {
            if normals.len() != n {
                return Err(format!("{} normals for {n} vertices", normals.len()));
            }
            if let Some((i, v)) = normals
                .iter()
                .enumerate()
                .find(|(_, v)| !v.iter().all(|c| c.is_finite()))
            {
                return Err(format!("vertex {i} has a non-finite normal {v:?}"));
            }
        }
        if let Some(colors) = &self.colors {
            if colors.len() != n {
                return Err(format!("{} colours for {n} vertices", colors.len()));
            }
        }
        for (f, face) in self.faces.iter().enumerate() {
            if let Some(&bad) = face.iter().find(|&&i| i as usize >= n) {
                return Err(format!(
                    "face {f} refers to vertex {bad}, but the mesh has {n} vertices"
                ));
            }
        }
        Ok(())
    }

    /// Unit vertex normals from the faces: the sum of the incident faces' normals weighted by their areas.
    ///
    /// The weight comes for free: the cross product `(b - a) × (c - a)` has length twice the triangle's area,
    /// so summing unnormalised cross products is area weighting, and a sliver triangle cannot swing the normal
    /// of a vertex it touches. Face orientation is the usual right-hand rule (counter-clockwise seen from the
    /// front), the convention PoissonRecon and COLMAP write. Sums are taken in `f64`.
    ///
    /// A vertex with no usable normal — referenced by no face, or only by zero-area faces, or whose face normals
    /// cancel exactly — gets `[0.0, 0.0, 0.0]`: a defined "no direction" that callers can test for and that
    /// contributes no shading, rather than NaN or an invented direction. Faces with an out-of-range index are
    /// skipped (an unvalidated mesh never panics here).
    pub fn vertex_normals_from_faces(&self) -> Vec<[f32; 3]> {
        let n = self.vertices.len();
        let mut sums = vec![[0.0f64; 3]; n];
        for face in &self.faces {
            let [ia, ib, ic] = face.map(|i| i as usize);
            if ia >= n || ib >= n || ic >= n {
                continue;
            }
            let [a, b, c] = [ia, ib, ic].map(|i| self.vertices[i].map(f64::from));
            let cross = edge_cross(a, b, c);
            if !cross.iter().all(|c| c.is_finite()) {
                continue;
            }
            for i in [ia, ib, ic] {
                for k in 0..3 {
                    sums[i][k] += cross[k];
                }
            }
        }
        sums.into_iter()
            .map(|s| {
                let len = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
                if len > 0.0 && len.is_finite() {
                    [
                        (s[0] / len) as f32,
                        (s[1] / len) as f32,
                        (s[2] / len) as f32,
                    ]
                } else {
                    [0.0; 3]
                }
            })
            .collect()
    }
}

/// Names COLMAP's `ReadPlyMesh` accepts for the colour channels, in channel order.
const COLOR_NAMES: [[&str; 3]; 3] = [
    ["red", "r", "diffuse_red"],
    ["green", "g", "diffuse_green"],
    ["blue", "b", "diffuse_blue"],
];

/// Names of the face list property, in order of preference.
const FACE_LIST_NAMES: [&str; 2] = ["vertex_indices", "vertex_index"];

/// The channel (0, 1, 2) a colour property name stands for.
fn color_channel(name: &str) -> Option<usize> {
    COLOR_NAMES.iter().position(|names| names.contains(&name))
}

/// One vertex record as parsed; which fields mean something is decided from the header.
struct VertexRecord {
    xyz: [f32; 3],
    normal: [f32; 3],
    color: [u8; 3],
}

impl VertexRecord {
    /// Stores a numeric value under `name` (coordinates and normals; colours have their own scaling).
    fn set_number(&mut self, name: &str, value: f64) -> ply_rs_bw::ply::PropertyAccessResult {
        use ply_rs_bw::ply::PropertyAccessResult::{Ignored, Set};
        let slot = match name {
            "x" => &mut self.xyz[0],
            "y" => &mut self.xyz[1],
            "z" => &mut self.xyz[2],
            "nx" => &mut self.normal[0],
            "ny" => &mut self.normal[1],
            "nz" => &mut self.normal[2],
            _ => return Ignored,
        };
        // A double too large for f32 becomes infinite and is reported as non-finite later.
        *slot = value as f32;
        Set
    }

    /// Stores a colour channel already scaled to 0..=255, or a coordinate if the name is not a colour.
    fn set_color_or_number(
        &mut self,
        name: &str,
        code: u8,
        value: f64,
    ) -> ply_rs_bw::ply::PropertyAccessResult {
        match color_channel(name) {
            Some(c) => {
                self.color[c] = code;
                ply_rs_bw::ply::PropertyAccessResult::Set
            }
            None => self.set_number(name, value),
        }
    }
}

impl PropertyAccess for VertexRecord {
    fn new() -> Self {
        VertexRecord {
            xyz: [0.0; 3],
            normal: [0.0; 3],
            color: [0; 3],
        }
    }
    fn set_char(&mut self, name: &str, v: i8) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_number(name, f64::from(v))
    }
    fn set_uchar(&mut self, name: &str, v: u8) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_color_or_number(name, v, f64::from(v))
    }
    fn set_short(&mut self, name: &str, v: i16) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_number(name, f64::from(v))
    }
    fn set_ushort(&mut self, name: &str, v: u16) -> ply_rs_bw::ply::PropertyAccessResult {
        let code = (u32::from(v) * 255 + 65535 / 2) / 65535;
        self.set_color_or_number(name, code as u8, f64::from(v))
    }
    fn set_int(&mut self, name: &str, v: i32) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_number(name, f64::from(v))
    }
    fn set_uint(&mut self, name: &str, v: u32) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_number(name, f64::from(v))
    }
    fn set_float(&mut self, name: &str, v: f32) -> ply_rs_bw::ply::PropertyAccessResult {
        let code = crate::srgb::unit_to_code(v, 255.0) as u8;
        self.set_color_or_number(name, code, f64::from(v))
    }
    fn set_double(&mut self, name: &str, v: f64) -> ply_rs_bw::ply::PropertyAccessResult {
        let code = crate::srgb::unit_to_code(v as f32, 255.0) as u8;
        self.set_color_or_number(name, code, v)
    }
}

/// What a face record's vertex list turned out to be.
#[derive(Clone, Copy, PartialEq, Eq)]
enum FaceStatus {
    /// No list was seen (cannot happen once the header is checked, kept for safety).
    Missing,
    /// At least three non-negative indices: `head` holds the first three, `tail` the rest.
    Ok,
    /// Fewer than three indices; `len` says how many.
    TooFew,
    /// A negative index: `head[0]` is its position in the list, `head[1]` the value's bits as `i32`.
    Negative,
}

/// One face record as parsed, kept small (triangles need no heap allocation) since meshes have millions.
struct FaceRecord {
    head: [u32; 3],
    tail: Option<Box<[u32]>>,
    len: usize,
    status: FaceStatus,
}

impl FaceRecord {
    /// Stores the vertex list; every PLY integer type fits in `i64`.
    fn set_indices<T: Copy + Into<i64>>(
        &mut self,
        name: &str,
        list: &[T],
    ) -> ply_rs_bw::ply::PropertyAccessResult {
        if !FACE_LIST_NAMES.contains(&name) {
            return ply_rs_bw::ply::PropertyAccessResult::Ignored;
        }
        self.len = list.len();
        let mut converted = Vec::with_capacity(list.len().saturating_sub(3));
        for (pos, &value) in list.iter().enumerate() {
            let value: i64 = value.into();
            let Ok(index) = u32::try_from(value) else {
                // Only signed types (at most 32 bits) can be negative; u32 always converts.
                self.status = FaceStatus::Negative;
                self.head = [pos as u32, value as i32 as u32, 0];
                return ply_rs_bw::ply::PropertyAccessResult::Set;
            };
            if pos < 3 {
                self.head[pos] = index;
            } else {
                converted.push(index);
            }
        }
        if list.len() < 3 {
            self.status = FaceStatus::TooFew;
        } else {
            self.status = FaceStatus::Ok;
            if !converted.is_empty() {
                self.tail = Some(converted.into_boxed_slice());
            }
        }
        ply_rs_bw::ply::PropertyAccessResult::Set
    }
}

impl PropertyAccess for FaceRecord {
    fn new() -> Self {
        FaceRecord {
            head: [0; 3],
            tail: None,
            len: 0,
            status: FaceStatus::Missing,
        }
    }
    fn set_list_char(&mut self, name: &str, v: Vec<i8>) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_indices(name, &v)
    }
    fn set_list_uchar(&mut self, name: &str, v: Vec<u8>) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_indices(name, &v)
    }
    fn set_list_short(&mut self, name: &str, v: Vec<i16>) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_indices(name, &v)
    }
    fn set_list_ushort(&mut self, name: &str, v: Vec<u16>) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_indices(name, &v)
    }
    fn set_list_int(&mut self, name: &str, v: Vec<i32>) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_indices(name, &v)
    }
    fn set_list_uint(&mut self, name: &str, v: Vec<u32>) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_indices(name, &v)
    }
}

/// A record of an element `hlr` does not use: everything is read past and dropped (zero-sized, so a skipped
/// element costs no memory).
struct Skipped;

impl PropertyAccess for Skipped {
    fn new() -> Self {
        Skipped
    }
}

/// Bytes of one binary scalar.
fn scalar_size(t: &ScalarType) -> u64 {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// The PLY header name of a scalar type, for messages.
fn scalar_name(t: &ScalarType) -> &'static str {
    match t {
        ScalarType::Char => "char",
        ScalarType::UChar => "uchar",
        ScalarType::Short => "short",
        ScalarType::UShort => "ushort",
        ScalarType::Int => "int",
        ScalarType::UInt => "uint",
        ScalarType::Float => "float",
        ScalarType::Double => "double",
    }
}

/// The fewest bytes one record of `element` can take, given the encoding.
///
/// The list named `face_list` counts with three entries (a face with fewer is an error anyway), every other
/// list with none. Ascii: every value is at least one
/// character plus one separator or line break.
fn min_record_bytes(element: &ElementDef, encoding: Encoding, face_list: Option<&str>) -> u64 {
    let mut bytes = 0u64;
    for (name, property) in &element.properties {
        let min_list_len = if Some(name.as_str()) == face_list {
            3
        } else {
            0
        };
        bytes += match (&property.data_type, encoding) {
            (PropertyType::Scalar(_), Encoding::Ascii) => 2,
            (PropertyType::List(..), Encoding::Ascii) => 2 + 2 * min_list_len,
            (PropertyType::Scalar(t), _) => scalar_size(t),
            (PropertyType::List(count, item), _) => {
                scalar_size(count) + min_list_len * scalar_size(item)
            }
        };
    }
    bytes
}

/// The name of the face list property of `face`, checked to be a list of integers.
fn face_list_name(path: &Path, face: &ElementDef) -> Result<String> {
    let present: Vec<&str> = FACE_LIST_NAMES
        .iter()
        .copied()
        .filter(|n| face.properties.contains_key(*n))
        .collect();
    let name = match present.as_slice() {
        [one] => *one,
        [] => {
            return Err(Error::format(
                path,
                "PLY element 'face' has no 'vertex_indices' (or 'vertex_index') list",
            ))
        }
        _ => {
            return Err(Error::format(
                path,
                "PLY element 'face' has both 'vertex_indices' and 'vertex_index'; which one is meant is unclear",
            ))
        }
    };
    match face.properties.get(name).map(|p| &p.data_type) {
        Some(PropertyType::List(count, item))
            if !matches!(count, ScalarType::Float | ScalarType::Double)
                && !matches!(item, ScalarType::Float | ScalarType::Double) =>
        {
            Ok(name.to_owned())
        }
        Some(PropertyType::List(count, item)) => Err(Error::format(
            path,
            format!(
                "PLY face property '{name}' is a list {} {}; counts and indices must be integers",
                scalar_name(count),
                scalar_name(item)
            ),
        )),
        _ => Err(Error::format(
            path,
            format!("PLY face property '{name}' is a scalar; it must be a list of vertex indices"),
        )),
    }
}

/// Which optional vertex attributes the header declares; an error for half-declared or oddly typed ones.
fn vertex_layout(path: &Path, vertex: &ElementDef) -> Result<(bool, bool)> {
    let scalar_type = |name: &str| -> Result<Option<ScalarType>> {
        match vertex.properties.get(name).map(|p| &p.data_type) {
            None => Ok(None),
            Some(PropertyType::Scalar(t)) => Ok(Some(t.clone())),
            Some(PropertyType::List(..)) => Err(Error::format(
                path,
                format!("PLY vertex property '{name}' is a list; it must be a single number"),
            )),
        }
    };
    for axis in ["x", "y", "z"] {
        if scalar_type(axis)?.is_none() {
            return Err(Error::format(
                path,
                format!("PLY element 'vertex' has no '{axis}' property"),
            ));
        }
    }
    let normal_count = ["nx", "ny", "nz"]
        .iter()
        .map(|n| scalar_type(n).map(|t| t.is_some()))
        .collect::<Result<Vec<bool>>>()?
        .into_iter()
        .filter(|&b| b)
        .count();
    if normal_count != 0 && normal_count != 3 {
        return Err(Error::format(
            path,
            "PLY vertex normals are incomplete: 'nx', 'ny' and 'nz' must all be present or all absent",
        ));
    }
    let mut color_count = 0;
    for names in COLOR_NAMES {
        let found: Vec<&str> = names
            .iter()
            .copied()
            .filter(|n| vertex.properties.contains_key(*n))
            .collect();
        if found.len() > 1 {
            return Err(Error::format(
                path,
                format!("PLY vertex has several properties for one colour channel: {found:?}"),
            ));
        }
        if let Some(name) = found.first() {
            color_count += 1;
            if let Some(t) = scalar_type(name)? {
                if !matches!(
                    t,
                    ScalarType::UChar | ScalarType::UShort | ScalarType::Float | ScalarType::Double
                ) {
                    return Err(Error::format(
                        path,
                        format!(
                            "PLY vertex colour '{name}' is {}; hlr reads uchar (0..255), ushort (0..65535) \
                             or float/double (0..1)",
                            scalar_name(&t)
                        ),
                    ));
                }
            }
        }
    }
    if color_count != 0 && color_count != 3 {
        return Err(Error::format(
            path,
            "PLY vertex colours are incomplete: red, green and blue must all be present or all absent",
        ));
    }
    Ok((normal_count == 3, color_count == 3))
}

/// Checks every element count against the bytes after the header, before anything is allocated from it.
fn check_counts_against_size(
    path: &Path,
    header: &Header,
    face_list: Option<&str>,
    payload_bytes: u64,
) -> Result<()> {
    let mut needed: u128 = 0;
    for (name, element) in &header.elements {
        if element.count == 0 {
            continue;
        }
        if element.properties.is_empty() {
            return Err(Error::format(
                path,
                format!(
                    "PLY element '{name}' claims {} records but has no properties",
                    element.count
                ),
            ));
        }
        let list = if name == "face" { face_list } else { None };
        let per_record = min_record_bytes(element, header.encoding, list);
        needed += u128::from(per_record) * element.count as u128;
        // Ascii: the last line may lack its line break.
        let slack = u128::from(header.encoding == Encoding::Ascii);
        if needed > u128::from(payload_bytes) + slack {
            return Err(Error::format(
                path,
                format!(
                    "PLY header claims {} '{name}' records, which need at least {per_record} bytes each{}, \
                     but only {payload_bytes} bytes follow the header: the file is truncated or its header is \
                     corrupt",
                    element.count,
                    if list.is_some() { " (a face has at least 3 vertices)" } else { "" }
                ),
            ));
        }
    }
    Ok(())
}

/// Reads a PLY surface mesh (see the module documentation for what is accepted and checked).
pub fn read_ply(path: impl AsRef<Path>) -> Result<Mesh> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut reader = Reader::new(BufReader::new(file));
    let ply_error = |what: &str, e: ply_rs_bw::parser::ParseError| {
        Error::format(path, format!("PLY {what}: {e}"))
    };

    let header = Parser::<Skipped>::new()
        .read_header(&mut reader)
        .map_err(|e| ply_error("header", e))?;
    // BufReader's stream_position accounts for what it has buffered but not handed out.
    let header_end = reader
        .get_mut()
        .stream_position()
        .map_err(|e| Error::io(path, e))?;

    let vertex_def = header
        .elements
        .get("vertex")
        .ok_or_else(|| Error::format(path, "PLY has no 'vertex' element: not a mesh"))?;
    let (has_normals, has_colors) = vertex_layout(path, vertex_def)?;
    let face_def = header
        .elements
        .get("face")
        .filter(|f| f.count > 0)
        .ok_or_else(|| {
            Error::format(
                path,
                "PLY has no faces: hlr needs a surface mesh, not a point cloud (run poisson_mesher or \
                 delaunay_mesher, or name a mesh)",
            )
        })?;
    let face_list = face_list_name(path, face_def)?;
    check_counts_against_size(
        path,
        &header,
        Some(face_list.as_str()),
        file_len.saturating_sub(header_end),
    )?;
    let vertex_count = vertex_def.count;
    if vertex_count as u64 > 1u64 << 32 {
        return Err(Error::format(
            path,
            format!(
                "PLY has {vertex_count} vertices; face indices are 32-bit, at most 2^32 vertices"
            ),
        ));
    }

    let mut vertex_records = Vec::new();
    let mut face_records = Vec::new();
    for (name, element) in &header.elements {
        let what = format!("element '{name}'");
        match name.as_str() {
            "vertex" => {
                vertex_records = Parser::<VertexRecord>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(|e| ply_error(&what, e))?;
            }
            "face" => {
                face_records = Parser::<FaceRecord>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(|e| ply_error(&what, e))?;
            }
            _ => {
                Parser::<Skipped>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(|e| ply_error(&what, e))?;
            }
        }
    }

    let mut vertices = Vec::with_capacity(vertex_records.len());
    let mut normals = Vec::with_capacity(if has_normals { vertex_records.len() } else { 0 });
    let mut colors = Vec::with_capacity(if has_colors { vertex_records.len() } else { 0 });
    for (i, record) in vertex_records.iter().enumerate() {
        if !record.xyz.iter().all(|c| c.is_finite()) {
            return Err(Error::format(
                path,
                format!(
                    "PLY vertex {i} has a non-finite coordinate {:?} (NaN, infinite, or too large for f32)",
                    record.xyz
                ),
            ));
        }
        if has_normals && !record.normal.iter().all(|c| c.is_finite()) {
            return Err(Error::format(
                path,
                format!("PLY vertex {i} has a non-finite normal {:?}", record.normal),
            ));
        }
        vertices.push(record.xyz);
        if has_normals {
            normals.push(record.normal);
        }
        if has_colors {
            colors.push(record.color);
        }
    }
    drop(vertex_records);

    let n = vertices.len();
    let check_index = |f: usize, index: u32| -> Result<()> {
        if index as usize >= n {
            Err(Error::format(
                path,
                format!("PLY face {f} refers to vertex {index}, but the file has {n} vertices"),
            ))
        } else {
            Ok(())
        }
    };
    let mut faces = Vec::with_capacity(face_records.len());
    for (f, record) in face_records.iter().enumerate() {
        match record.status {
            FaceStatus::Ok => {}
            FaceStatus::Missing => {
                return Err(Error::format(
                    path,
                    format!("PLY face {f} has no '{face_list}' list"),
                ))
            }
            FaceStatus::TooFew => {
                return Err(Error::format(
                    path,
                    format!(
                        "PLY face {f} has {} vertices; a face needs at least 3",
                        record.len
                    ),
                ))
            }
            FaceStatus::Negative => {
                return Err(Error::format(
                    path,
                    format!(
                        "PLY face {f} has a negative vertex index {} (entry {})",
                        record.head[1] as i32, record.head[0]
                    ),
                ))
            }
        }
        for &index in record.head.iter().chain(record.tail.iter().flatten()) {
            check_index(f, index)?;
        }
        let first = record.head[0];
        let mut previous = record.head[2];
        faces.push(record.head);
        for &next in record.tail.iter().flatten() {
            faces.push([first, previous, next]);
            previous = next;
        }
    }

    Ok(Mesh {
        vertices,
        normals: has_normals.then_some(normals),
        colors: has_colors.then_some(colors),
        faces,
    })
}

/// Writes `mesh` as binary little-endian PLY laid out as COLMAP's meshers write it.
///
/// `format binary_little_endian 1.0`; vertex `float x y z`, then `float nx ny nz` if the mesh has normals, then
/// `uchar red green blue` if it has colours (the order and types of COLMAP's `WriteBinaryPlyPoints`); face
/// `list uchar int vertex_indices` (PoissonRecon's name; COLMAP's own reader goes by position, not name).
/// The mesh is validated first, so a file this writes always reads back.
pub fn write_ply(path: impl AsRef<Path>, mesh: &Mesh) -> Result<()> {
    let path = path.as_ref();
    mesh.validate()
        .map_err(|msg| Error::format(path, format!("cannot write mesh: {msg}")))?;
    if mesh.vertices.len() > i32::MAX as usize {
        return Err(Error::format(
            path,
            format!(
                "cannot write mesh: {} vertices do not fit the PLY 'int' index type",
                mesh.vertices.len()
            ),
        ));
    }
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = BufWriter::new(file);
    write_ply_to(&mut out, mesh)
        .and_then(|()| out.flush())
        .map_err(|e| Error::io(path, e))
}

/// The body of [`write_ply`], on any writer.
fn write_ply_to(out: &mut impl Write, mesh: &Mesh) -> std::io::Result<()> {
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    header.push_str(&format!("element vertex {}\n", mesh.vertices.len()));
    header.push_str("property float x\nproperty float y\nproperty float z\n");
    if mesh.normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if mesh.colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    header.push_str(&format!("element face {}\n", mesh.faces.len()));
    header.push_str("property list uchar int vertex_indices\nend_header\n");
    out.write_all(header.as_bytes())?;

    for (i, v) in mesh.vertices.iter().enumerate() {
        for c in v {
            out.write_all(&c.to_le_bytes())?;
        }
        if let Some(normal) = mesh.normals.as_ref().and_then(|n| n.get(i)) {
            for c in normal {
                out.write_all(&c.to_le_bytes())?;
            }
        }
        if let Some(color) = mesh.colors.as_ref().and_then(|c| c.get(i)) {
            out.write_all(color)?;
        }
    }
    for face in &mesh.faces {
        out.write_all(&[3u8])?;
        for &index in face {
            // validate() and the vertex-count check above keep every index within i32.
            out.write_all(&(index as i32).to_le_bytes())?;
        }
    }
    Ok(())
}

/// Counts of the defects reconstructed meshes commonly have. None of them stops a run (the rasterizer's z-buffer
/// and the solver tolerate them); they are reported so a user knows what the mesh is like.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct MeshDefects {
    /// Faces with two equal corners or zero area.
    pub zero_area_faces: usize,
    /// Faces whose corner set repeats an earlier face's (either orientation).
    pub duplicate_faces: usize,
    /// Vertices no face uses.
    pub unreferenced_vertices: usize,
    /// Edges used by exactly one face (holes and open borders).
    pub boundary_edges: usize,
    /// Edges used by more than two faces.
    pub non_manifold_edges: usize,
}

impl Mesh {
    /// Counts the mesh's defects ([`MeshDefects`]).
    ///
    /// The repeated faces and the edges' uses are counted by sorting keys, in parallel, not by hashing: for
    /// the million faces of a studio mesh a hash map of three million edges took most of a second on one
    /// core, before any view was read.
    pub fn defects(&self) -> MeshDefects {
        use rayon::prelude::*;
        let mut used = vec![false; self.vertices.len()];
        for &v in self.faces.iter().flatten() {
            if let Some(u) = used.get_mut(v as usize) {
                *u = true;
            }
        }
        let zero_area_faces = self.faces.par_iter().filter(|f| self.zero_area(f)).count();
        // A face's corners as a set: its sorted ids, packed in one integer.
        let mut face_keys: Vec<u128> = self
            .faces
            .par_iter()
            .map(|f| {
                let mut key = *f;
                key.sort_unstable();
                (u128::from(key[0]) << 64) | (u128::from(key[1]) << 32) | u128::from(key[2])
            })
            .collect();
        face_keys.par_sort_unstable();
        let distinct_faces = runs(&face_keys).count();
        // An edge whichever way a face walks it: (smaller id, larger id).
        let mut edge_keys: Vec<u64> = self
            .faces
            .par_iter()
            .flat_map_iter(|f| {
                [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])]
                    .map(|(a, b)| (u64::from(a.min(b)) << 32) | u64::from(a.max(b)))
            })
            .collect();
        edge_keys.par_sort_unstable();
        let (mut boundary_edges, mut non_manifold_edges) = (0, 0);
        for uses in runs(&edge_keys) {
            match uses {
                1 => boundary_edges += 1,
                2 => {}
                _ => non_manifold_edges += 1,
            }
        }
        MeshDefects {
            zero_area_faces,
            duplicate_faces: self.faces.len() - distinct_faces,
            unreferenced_vertices: used.iter().filter(|u| !**u).count(),
            boundary_edges,
            non_manifold_edges,
        }
    }

    /// Whether face `f` has two equal corners or zero area (a corner beyond the vertices counts as zero area).
    fn zero_area(&self, f: &[u32; 3]) -> bool {
        if f[0] == f[1] || f[1] == f[2] || f[2] == f[0] {
            return true;
        }
        let corner = |i: usize| self.vertices.get(f[i] as usize);
        let (Some(a), Some(b), Some(c)) = (corner(0), corner(1), corner(2)) else {
            return true;
        };
        let n = edge_cross(*a, *b, *c);
        n[0] * n[0] + n[1] * n[1] + n[2] * n[2] == 0.0
    }
}

/// `(b − a) × (c − a)`: the normal of triangle `a b c` with twice its area as length.
fn edge_cross<T>(a: [T; 3], b: [T; 3], c: [T; 3]) -> [T; 3]
where
    T: Copy + std::ops::Sub<Output = T> + std::ops::Mul<Output = T>,
{
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    [
        u[1] * w[2] - u[2] * w[1],
        u[2] * w[0] - u[0] * w[2],
        u[0] * w[1] - u[1] * w[0],
    ]
}

/// The lengths of the runs of equal values in sorted `keys`, in order.
fn runs<T: PartialEq>(keys: &[T]) -> impl Iterator<Item = usize> + '_ {
    keys.chunk_by(|a, b| a == b).map(<[T]>::len)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may unwrap (project rule); library code never does.
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A unit tetrahedron without normals or colours (the mutation tests build on it too).
    pub(crate) fn tetrahedron() -> Mesh {
        Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            normals: None,
            colors: None,
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    fn write_bytes(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    }

    fn err_text(result: Result<Mesh>) -> String {
        match result {
            Ok(m) => panic!("expected an error, got {m:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn binary_round_trip_with_normals_and_colors() {
        let dir = tempfile::tempdir().unwrap();
        let mut mesh = tetrahedron();
        mesh.normals = Some(mesh.vertex_normals_from_faces());
        mesh.colors = Some(vec![[1, 2, 3], [250, 0, 7], [9, 9, 9], [255, 128, 0]]);
        let path = dir.path().join("m.ply");
        write_ply(&path, &mesh).unwrap();
        assert_eq!(read_ply(&path).unwrap(), mesh);

        let plain = tetrahedron();
        write_ply(&path, &plain).unwrap();
        assert_eq!(read_ply(&path).unwrap(), plain);
    }

    #[test]
    fn writer_header_matches_colmap_layout() {
        let mut mesh = tetrahedron();
        mesh.colors = Some(vec![[0; 3]; 4]);
        let mut bytes = Vec::new();
        write_ply_to(&mut bytes, &mesh).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        let header = text.split("end_header\n").next().unwrap();
        assert_eq!(
            header,
            "ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n\
             property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
             element face 4\nproperty list uchar int vertex_indices\n"
        );
        let header_len = header.len() + "end_header\n".len();
        assert_eq!(bytes.len(), header_len + 4 * 15 + 4 * 13);
    }

    #[test]
    fn ascii_polygons_are_fan_triangulated() {
        let dir = tempfile::tempdir().unwrap();
        let text =
            "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 5\nproperty double x\n\
                    property double y\nproperty double z\nproperty float value\nelement face 2\n\
                    property list uchar uint vertex_index\nproperty uchar flags\nend_header\n\
                    0 0 0 1\n1 0 0 1\n1 1 0 1\n0 1 0 1\n0.5 0.5 1 1\n4 0 1 2 3 7\n3 0 1 4 0\n";
        let path = write_bytes(&dir, "quad.ply", text.as_bytes());
        let mesh = read_ply(&path).unwrap();
        assert_eq!(mesh.vertices.len(), 5);
        assert_eq!(mesh.vertices[4], [0.5, 0.5, 1.0]);
        assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]]);
        assert!(mesh.normals.is_none() && mesh.colors.is_none());
    }

    /// A big-endian file with double coordinates, ushort colours, a char count and short indices, and an
    /// extra element after the faces.
    #[test]
    fn big_endian_with_odd_types() {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty double x\n\
                          property double y\nproperty double z\nproperty ushort red\nproperty ushort green\n\
                          property ushort blue\nelement face 1\nproperty list char short vertex_indices\n\
                          element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n"
            .to_vec();
        for (xyz, rgb) in [
            ([0.0f64, 0.0, 0.0], [0u16, 65535, 257]),
            ([1.0, 0.0, 0.0], [128, 32896, 65000]),
            ([0.0, 1.0, 2.5], [1, 2, 3]),
        ] {
            for c in xyz {
                bytes.extend_from_slice(&c.to_be_bytes());
            }
            for c in rgb {
                bytes.extend_from_slice(&c.to_be_bytes());
            }
        }
        bytes.push(3);
        for i in [0i16, 1, 2] {
            bytes.extend_from_slice(&i.to_be_bytes());
        }
        bytes.extend_from_slice(&0i32.to_be_bytes());
        bytes.extend_from_slice(&1i32.to_be_bytes());
        let path = write_bytes(&dir, "be.ply", &bytes);
        let mesh = read_ply(&path).unwrap();
        assert_eq!(mesh.vertices[2], [0.0, 1.0, 2.5]);
        assert_eq!(mesh.faces, vec![[0, 1, 2]]);
        assert_eq!(
            mesh.colors.unwrap(),
            vec![[0, 255, 1], [0, 128, 253], [0, 0, 0]]
        );
    }

    #[test]
    fn float_colors_and_normals_in_little_endian() {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                          property float y\nproperty float z\nproperty float nx\nproperty float ny\n\
                          property float nz\nproperty float diffuse_red\nproperty float diffuse_green\n\
                          property float diffuse_blue\nproperty float alpha\nelement face 1\n\
                          property list int int vertex_indices\nend_header\n"
            .to_vec();
        for v in [
            [0.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.5, 1.0, 1.0],
            [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, -1.0, 0.25, 1.0],
            [0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.1, 0.2, 0.3, 1.0],
        ] {
            for c in v {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        for i in [3i32, 0, 1, 2] {
            bytes.extend_from_slice(&i.to_le_bytes());
        }
        let path = write_bytes(&dir, "f.ply", &bytes);
        let mesh = read_ply(&path).unwrap();
        assert_eq!(mesh.normals.unwrap(), vec![[0.0, 0.0, 1.0]; 3]);
        assert_eq!(
            mesh.colors.unwrap(),
            vec![[0, 128, 255], [255, 0, 64], [26, 51, 77]]
        );
    }

    #[test]
    fn point_cloud_is_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
                    property float z\nend_header\n0 0 0\n1 1 1\n";
        let path = write_bytes(&dir, "fused.ply", text.as_bytes());
        let msg = err_text(read_ply(&path));
        assert!(msg.contains("fused.ply"), "{msg}");
        assert!(
            msg.contains("no faces: hlr needs a surface mesh, not a point cloud"),
            "{msg}"
        );

        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                    property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n";
        let path = write_bytes(&dir, "empty-faces.ply", text.as_bytes());
        assert!(err_text(read_ply(&path)).contains("no faces"));
    }

    #[test]
    fn bad_indices_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                    property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n\
                    0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        let path = write_bytes(&dir, "range.ply", format!("{head}3 0 1 3\n").as_bytes());
        let msg = err_text(read_ply(&path));
        assert!(
            msg.contains("range.ply") && msg.contains("face 1 refers to vertex 3"),
            "{msg}"
        );
        assert!(msg.contains("3 vertices"), "{msg}");

        let path = write_bytes(&dir, "neg.ply", format!("{head}3 0 -2 1\n").as_bytes());
        let msg = err_text(read_ply(&path));
        assert!(
            msg.contains("face 1 has a negative vertex index -2 (entry 1)"),
            "{msg}"
        );

        // Padded so that the size check passes and the face itself is what is reported.
        let path = write_bytes(&dir, "two.ply", format!("{head}2 0 1    \n").as_bytes());
        let msg = err_text(read_ply(&path));
        assert!(msg.contains("face 1 has 2 vertices"), "{msg}");
    }

    #[test]
    fn non_finite_vertex_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes =
            b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                          property float y\nproperty float z\nelement face 1\n\
                          property list uchar int vertex_indices\nend_header\n"
                .to_vec();
        for c in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, f32::NAN, 0.0] {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
        bytes.push(3);
        for i in [0i32, 1, 2] {
            bytes.extend_from_slice(&i.to_le_bytes());
        }
        let path = write_bytes(&dir, "nan.ply", &bytes);
        let msg = err_text(read_ply(&path));
        assert!(
            msg.contains("nan.ply") && msg.contains("vertex 2 has a non-finite"),
            "{msg}"
        );
    }

    #[test]
    fn absurd_counts_fail_fast() {
        let dir = tempfile::tempdir().unwrap();
        let text = "ply\nformat binary_little_endian 1.0\nelement vertex 1099511627776\nproperty float x\n\
                    property float y\nproperty float z\nelement face 1\n\
                    property list uchar int vertex_indices\nend_header\n0123456789";
        let path = write_bytes(&dir, "huge.ply", text.as_bytes());
        let start = std::time::Instant::now();
        let msg = err_text(read_ply(&path));
        assert!(start.elapsed().as_secs() < 2);
        assert!(
            msg.contains("huge.ply") && msg.contains("1099511627776 'vertex' records"),
            "{msg}"
        );

        let text =
            "ply\nformat binary_little_endian 1.0\nelement junk 1099511627776\nelement vertex 3\n\
                    property float x\nproperty float y\nproperty float z\nelement face 1\n\
                    property list uchar int vertex_indices\nend_header\n";
        let path = write_bytes(&dir, "junk.ply", text.as_bytes());
        assert!(err_text(read_ply(&path)).contains("no properties"));

        // Faces: three int indices at least per face.
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                    property float z\nelement face 4000000000\nproperty list uchar int vertex_indices\n\
                    end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        let path = write_bytes(&dir, "faces.ply", text.as_bytes());
        let msg = err_text(read_ply(&path));
        assert!(
            msg.contains("4000000000 'face' records") && msg.contains("at least 3 vertices"),
            "{msg}"
        );
    }

    #[test]
    fn truncated_and_garbage_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let mut mesh = tetrahedron();
        mesh.colors = Some(vec![[1, 2, 3]; 4]);
        let mut bytes = Vec::new();
        write_ply_to(&mut bytes, &mesh).unwrap();
        for cut in [0, 3, 20, bytes.len() / 2, bytes.len() - 1] {
            let path = write_bytes(&dir, "cut.ply", &bytes[..cut]);
            let msg = err_text(read_ply(&path));
            assert!(msg.contains("cut.ply"), "{msg}");
        }
        let path = write_bytes(&dir, "garbage.ply", b"\x89PNG\r\n\x1a\nnot a ply at all");
        assert!(err_text(read_ply(&path)).contains("garbage.ply"));
        let missing = dir.path().join("missing.ply");
        let err = read_ply(&missing).unwrap_err();
        assert!(matches!(err, Error::Io { .. }));
        assert!(err.to_string().contains("missing.ply"));
    }

    #[test]
    fn header_problems_are_explained() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            ("property float x\nproperty float y\n", "no 'z' property"),
            (
                "property float x\nproperty float y\nproperty float z\nproperty float nx\n",
                "normals are incomplete",
            ),
            (
                "property float x\nproperty float y\nproperty float z\nproperty int red\n\
                 property int green\nproperty int blue\n",
                "colour 'red' is int",
            ),
        ];
        for (props, expected) in cases {
            let text = format!(
                "ply\nformat ascii 1.0\nelement vertex 1\n{props}element face 1\n\
                 property list uchar int vertex_indices\nend_header\n0 0 0 0 0 0 0\n3 0 0 0\n"
            );
            let path = write_bytes(&dir, "h.ply", text.as_bytes());
            let msg = err_text(read_ply(&path));
            assert!(msg.contains(expected), "{msg}");
        }
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                    property float z\nelement face 1\nproperty list uchar float vertex_indices\nend_header\n\
                    0 0 0\n3 0 0 0\n";
        let path = write_bytes(&dir, "fl.ply", text.as_bytes());
        assert!(err_text(read_ply(&path)).contains("must be integers"));
    }

    #[test]
    fn normals_from_faces() {
        let mesh = tetrahedron();
        let normals = mesh.vertex_normals_from_faces();
        // The corner at the origin touches three unit right triangles facing -x, -y and -z.
        let s = 1.0 / 3f32.sqrt();
        for k in 0..3 {
            assert!((normals[0][k] + s).abs() < 1e-6, "{normals:?}");
        }
        // Vertex 3 = (0,0,1) touches the -x and -y faces (area 1/2 each) and the slanted face (area √3/2,
        // normal (1,1,1)/√3): area weighting sums to exactly +z, while an unweighted mean would not.
        assert_eq!(normals[3], [0.0, 0.0, 1.0]);
        for n in &normals {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            assert!((len - 1.0).abs() < 1e-6);
        }
        // A flat square in z = 0, counter-clockwise: every normal +z.
        let square = Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            faces: vec![[0, 1, 2], [0, 2, 3]],
            ..Mesh::default()
        };
        assert_eq!(square.vertex_normals_from_faces(), vec![[0.0, 0.0, 1.0]; 4]);
    }

    #[test]
    fn normals_fallback_is_zero_never_nan() {
        let mesh = Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [2.0, 0.0, 0.0],
                [5.0, 5.0, 5.0],
                [f32::MAX, 0.0, 0.0],
                [0.0, f32::MAX, 0.0],
            ],
            // A zero-area face, an out-of-range face, an overflowing face; vertex 3 is unreferenced.
            faces: vec![[0, 1, 2], [0, 1, 99], [0, 4, 5]],
            ..Mesh::default()
        };
        let normals = mesh.vertex_normals_from_faces();
        assert_eq!(normals.len(), 6);
        for n in &normals {
            assert!(n.iter().all(|c| c.is_finite()), "{normals:?}");
        }
        assert_eq!(normals[1], [0.0; 3]);
        assert_eq!(normals[3], [0.0; 3]);
    }

    #[test]
    fn validate_reports_problems() {
        let mut mesh = tetrahedron();
        assert!(mesh.validate().is_ok());
        mesh.faces.push([0, 1, 4]);
        assert!(mesh
            .validate()
            .unwrap_err()
            .contains("face 4 refers to vertex 4"));
        mesh.faces.pop();
        mesh.normals = Some(vec![[0.0; 3]; 3]);
        assert!(mesh
            .validate()
            .unwrap_err()
            .contains("3 normals for 4 vertices"));
        mesh.normals = None;
        mesh.vertices[1][2] = f32::INFINITY;
        assert!(mesh.validate().unwrap_err().contains("vertex 1"));
        let dir = tempfile::tempdir().unwrap();
        let err = write_ply(dir.path().join("bad.ply"), &mesh).unwrap_err();
        assert!(err.to_string().contains("bad.ply"));
    }

    fn arb_mesh() -> impl Strategy<Value = Mesh> {
        (1usize..20).prop_flat_map(|n| {
            (
                prop::collection::vec(prop::array::uniform3(-1e6f32..1e6), n),
                prop::collection::vec(prop::array::uniform3(0u32..n as u32), 1..30),
                any::<bool>(),
                prop::option::of(prop::collection::vec(prop::array::uniform3(any::<u8>()), n)),
            )
                .prop_map(|(vertices, faces, with_normals, colors)| {
                    let mut mesh = Mesh {
                        vertices,
                        normals: None,
                        colors,
                        faces,
                    };
                    if with_normals {
                        mesh.normals = Some(mesh.vertex_normals_from_faces());
                    }
                    mesh
                })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn write_then_read_is_identity(mesh in arb_mesh()) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("p.ply");
            write_ply(&path, &mesh).unwrap();
            prop_assert_eq!(read_ply(&path).unwrap(), mesh);
        }

        #[test]
        fn corrupted_bytes_never_panic(mesh in arb_mesh(), flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8), cut in any::<prop::sample::Index>()) {
            let mut bytes = Vec::new();
            write_ply_to(&mut bytes, &mesh).unwrap();
            for (at, value) in flips {
                let i = at.index(bytes.len());
                bytes[i] ^= value;
            }
            let keep = cut.index(bytes.len() + 1);
            bytes.truncate(keep.max(bytes.len() / 2));
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("c.ply");
            std::fs::write(&path, &bytes).unwrap();
            if let Ok(m) = read_ply(&path) {
                prop_assert!(m.validate().is_ok());
                prop_assert!(!m.faces.is_empty());
            }
        }

        #[test]
        fn normals_are_unit_or_zero(mesh in arb_mesh()) {
            for n in mesh.vertex_normals_from_faces() {
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                prop_assert!(len == 0.0 || (len - 1.0).abs() < 1e-5, "{:?}", n);
            }
        }
    }

    /// The defects counted literally, by hashing every face and edge (what `defects` did before it sorted).
    fn defects_by_hashing(m: &Mesh) -> MeshDefects {
        use std::collections::{HashMap, HashSet};
        let mut d = MeshDefects::default();
        let mut used = vec![false; m.vertices.len()];
        let mut seen = HashSet::new();
        let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
        for f in &m.faces {
            for &v in f {
                if let Some(u) = used.get_mut(v as usize) {
                    *u = true;
                }
            }
            let mut key = *f;
            key.sort_unstable();
            if !seen.insert(key) {
                d.duplicate_faces += 1;
            }
            let p = |i: usize| m.vertices.get(f[i] as usize).copied();
            let area2 = match (p(0), p(1), p(2)) {
                (Some(a), Some(b), Some(c)) => {
                    let n = edge_cross(a, b, c);
                    n[0] * n[0] + n[1] * n[1] + n[2] * n[2]
                }
                _ => 0.0,
            };
            if key[0] == key[1] || key[1] == key[2] || area2 == 0.0 {
                d.zero_area_faces += 1;
            }
            for (a, b) in [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])] {
                *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        d.unreferenced_vertices = used.iter().filter(|u| !**u).count();
        for &n in edges.values() {
            match n {
                1 => d.boundary_edges += 1,
                2 => {}
                _ => d.non_manifold_edges += 1,
            }
        }
        d
    }

    proptest! {
        /// Sorting counts what hashing counts, on meshes with repeated, flipped, degenerate and dangling faces
        /// (indices up to 9 over 0-7 vertices, some on one point).
        #[test]
        fn defects_by_sorting_are_those_by_hashing(
            points in prop::collection::vec(prop::sample::select(vec![0.0f32, 1.0, 2.0]), 0..24),
            faces in prop::collection::vec([0u32..10, 0u32..10, 0u32..10], 0..40),
        ) {
            let vertices: Vec<[f32; 3]> = points.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
            let m = Mesh { vertices, normals: None, colors: None, faces };
            prop_assert_eq!(m.defects(), defects_by_hashing(&m));
        }
    }

    #[test]
    fn defects_are_counted() {
        let mut m = Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
                [5.0, 5.0, 5.0],
            ],
            normals: None,
            colors: None,
            faces: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
        };
        assert_eq!(
            m.defects(),
            MeshDefects {
                unreferenced_vertices: 1,
                ..Default::default()
            }
        );
        m.faces.push([1, 0, 2]); // duplicate, flipped: its edges are now used three times
        m.faces.push([0, 0, 1]); // zero area
        let d = m.defects();
        assert_eq!(d.duplicate_faces, 1);
        assert_eq!(d.zero_area_faces, 1);
        assert_eq!(d.non_manifold_edges, 3);
        m.faces = vec![[0, 1, 2]];
        assert_eq!(m.defects().boundary_edges, 3);
    }
}
