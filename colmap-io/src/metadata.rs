//! The photographs' metadata carried from an input image file to the files made from it, byte for byte.
//!
//! A cleaned image goes back to COLMAP (whose `feature_extractor` takes its focal-length prior from EXIF) and to
//! other tools (Metashape, RealityCapture, OpenMVG read EXIF too; colour-managed viewers read ICC profiles), so
//! every output image made from an input keeps what the input says about itself:
//!
//! - JPEG: every APPn segment and comment (EXIF in APP1 with its orientation and thumbnail, XMP and extended XMP
//!   in APP1, the ICC profile in its APP2 segments however many, IPTC in APP13, JFIF in APP0, and any other),
//!   in the input's order, before the encoder's tables. Two are left out because they describe the input's
//!   encoded data, not the photograph: APP14 `Adobe` (the colour transform of the input's scans; the output's are
//!   always YCbCr, or grey) and APP2 `MPF` (offsets to secondary images, an HDR gain map or a depth map, stored
//!   after the input's end of image, which the output does not hold; the run says so).
//! - PNG: `iCCP`, `sRGB`, `gAMA`, `cHRM`, `cICP`, `mDCV`, `cLLI` (the colour encoding, which the output keeps since
//!   it is written in the input's encoding and bit depth), and every ancillary chunk the PNG specification marks
//!   safe to copy into an edited image (`pHYs`, `tEXt`, `zTXt`, `iTXt`, `eXIf`, private ones), each where the
//!   input had it: before the image data or after it. Chunks tied to the old pixels (`tIME`, `bKGD`, `sBIT`,
//!   `tRNS`, `hIST`, `sPLT`, the palette) are not copied, as the specification says of an editor.
//! - TIFF: the ICC profile (`InterColorProfile`), through `image`'s TIFF encoder. The other tags (EXIF and GPS
//!   directories, XMP, IPTC, orientation, make and model, resolution, ...) are not written: `image`'s encoder
//!   writes only its own baseline tags, and the EXIF directory holds file offsets that would have to be rebuilt.
//!   [`ImageMetadata::not_carried`] names them, so the run can say so once.
//! - EXR: the header's attributes are not carried (hlr's EXR writer writes its own header).
//!
//! The container work is `img-parts` (JPEG segments and PNG chunks, kept as the bytes they were, without decoding
//! the pixels: small, maintained, no system libraries) and, for TIFF, the `tiff` crate that `image` already uses.
//! Pixels are written as stored, never rotated: COLMAP 3.8 reads images through FreeImage and does not apply the
//! EXIF orientation, and hlr does not either, so with the orientation tag kept every reader sees the output as
//! it sees the input.

use std::fs::File;
use std::io::{BufWriter, Cursor, Write};
use std::path::Path;

use img_parts::jpeg::{markers, Jpeg, JpegSegment};
use img_parts::png::{Png, PngChunk};
use img_parts::Bytes;

use crate::error::{Error, Result};
use crate::image_file::{
    encodable_info, encode_image, write_image, FileFormat, ImageInfo, RgbImage,
};

/// What an output image carries over from its input file (see the module doc); empty for a file with none.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ImageMetadata {
    /// JPEG: the segments to write after SOI, in the input's order.
    jpeg: Vec<JpegSegment>,
    /// PNG: the chunks that came before the first `IDAT`.
    png_head: Vec<PngChunk>,
    /// PNG: the chunks that came after the last `IDAT`.
    png_tail: Vec<PngChunk>,
    /// TIFF: the ICC profile.
    tiff_icc: Option<Vec<u8>>,
    /// What the input holds and the output keeps, in words ("EXIF", "ICC profile", "XMP", "tEXt", ...).
    carried: Vec<String>,
    /// What the input holds and the output cannot keep, in words.
    not_carried: Vec<String>,
}

/// Adds `name` to `list` unless it is there already.
fn push_name(list: &mut Vec<String>, name: impl Into<String>) {
    let name = name.into();
    if !list.contains(&name) {
        list.push(name);
    }
}

impl ImageMetadata {
    /// True when there is nothing to carry (the output is then written exactly as [`write_image`] writes it).
    pub fn is_empty(&self) -> bool {
        self.jpeg.is_empty()
            && self.png_head.is_empty()
            && self.png_tail.is_empty()
            && self.tiff_icc.is_none()
    }

    /// The pieces the outputs keep, in words, in the input's order.
    pub fn carried(&self) -> &[String] {
        &self.carried
    }

    /// The pieces of the input the output format cannot keep as hlr writes it, in words.
    pub fn not_carried(&self) -> &[String] {
        &self.not_carried
    }
}

/// The ASCII identifier at the start of an APPn segment's contents, up to its NUL (or the first 16 bytes).
fn segment_id(contents: &[u8]) -> &[u8] {
    let head = &contents[..contents.len().min(40)];
    match head.iter().position(|&b| b == 0) {
        Some(n) => &head[..n],
        None => &head[..head.len().min(16)],
    }
}

/// The name of a JPEG metadata segment, in words.
fn jpeg_segment_name(marker: u8, contents: &[u8]) -> String {
    let id = segment_id(contents);
    match (marker, id) {
        (markers::APP0, b"JFIF") => "JFIF".into(),
        (markers::APP0, b"JFXX") => "JFIF thumbnail".into(),
        (markers::APP1, b"Exif") => "EXIF".into(),
        (markers::APP1, b"http://ns.adobe.com/xap/1.0/") => "XMP".into(),
        (markers::APP1, b"http://ns.adobe.com/xmp/extension/") => "extended XMP".into(),
        (markers::APP2, b"ICC_PROFILE") => "ICC profile".into(),
        (markers::APP2, b"MPF") => "MPF secondary images".into(),
        (markers::APP2, b"FPXR") => "FlashPix".into(),
        (markers::APP13, b"Photoshop 3.0") => "IPTC".into(),
        (markers::APP14, b"Adobe") => "Adobe colour transform".into(),
        (markers::COM, _) => "comment".into(),
        (m, _) => format!("APP{}", m.wrapping_sub(markers::APP0)),
    }
}

/// True for a JPEG segment that is metadata (APPn or COM).
fn is_jpeg_metadata(marker: u8) -> bool {
    (markers::APP0..=markers::APP15).contains(&marker) || marker == markers::COM
}

/// True for a JPEG segment that describes the input's encoded data and must not be copied (see the module doc).
fn jpeg_segment_describes_the_encoding(marker: u8, contents: &[u8]) -> bool {
    marker == markers::APP14 || (marker == markers::APP2 && segment_id(contents) == b"MPF")
}

/// The PNG chunks that describe the colour encoding, copied although the PNG rule calls them unsafe to copy.
const PNG_COLOUR_CHUNKS: [&[u8; 4]; 7] = [
    b"iCCP", b"sRGB", b"gAMA", b"cHRM", b"cICP", b"mDCV", b"cLLI",
];

/// True for a PNG chunk an output keeps: the colour chunks, and every ancillary chunk marked safe to copy
/// (lower-case first and fourth letters).
fn png_chunk_is_carried(kind: [u8; 4]) -> bool {
    PNG_COLOUR_CHUNKS.iter().any(|c| **c == kind)
        || (kind[0].is_ascii_lowercase() && kind[3].is_ascii_lowercase())
}

/// Reads the metadata of the image file at `path` (JPEG, PNG or TIFF by their first bytes; anything else has
/// none). A file whose container cannot be parsed is an [`Error::Image`] naming it.
pub fn read_metadata(path: impl AsRef<Path>) -> Result<ImageMetadata> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.starts_with(&[0xFF, 0xD8]) {
        jpeg_metadata(path, bytes)
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        png_metadata(path, bytes)
    } else if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        tiff_metadata(path, bytes)
    } else {
        Ok(ImageMetadata::default())
    }
}

/// An `img-parts` error as ours.
fn container_error(path: &Path, e: img_parts::Error) -> Error {
    Error::image(path, format!("reading the metadata: {e}"))
}

fn jpeg_metadata(path: &Path, bytes: Vec<u8>) -> Result<ImageMetadata> {
    let jpeg = Jpeg::from_bytes(Bytes::from(bytes)).map_err(|e| container_error(path, e))?;
    let mut meta = ImageMetadata::default();
    for seg in jpeg.segments() {
        let (marker, contents) = (seg.marker(), seg.contents());
        if !is_jpeg_metadata(marker) {
            continue;
        }
        let name = jpeg_segment_name(marker, contents);
        if jpeg_segment_describes_the_encoding(marker, contents) {
            if marker == markers::APP2 {
                push_name(&mut meta.not_carried, name);
            }
            continue;
        }
        // An owned copy: the segment's bytes would otherwise keep the whole file alive.
        meta.jpeg.push(JpegSegment::new_with_contents(
            marker,
            Bytes::copy_from_slice(contents),
        ));
        push_name(&mut meta.carried, name);
    }
    Ok(meta)
}

fn png_metadata(path: &Path, bytes: Vec<u8>) -> Result<ImageMetadata> {
    let png = Png::from_bytes(Bytes::from(bytes)).map_err(|e| container_error(path, e))?;
    let mut meta = ImageMetadata::default();
    let mut seen_idat = false;
    for chunk in png.chunks() {
        let kind = chunk.kind();
        if &kind == b"IDAT" {
            seen_idat = true;
            continue;
        }
        if !png_chunk_is_carried(kind) {
            continue;
        }
        let copy = PngChunk::new(kind, Bytes::copy_from_slice(chunk.contents()));
        if seen_idat {
            meta.png_tail.push(copy);
        } else {
            meta.png_head.push(copy);
        }
        push_name(&mut meta.carried, String::from_utf8_lossy(&kind));
    }
    Ok(meta)
}

/// TIFF tags `image`'s encoder writes itself (or that only describe the old file's layout): not metadata.
const TIFF_STRUCTURAL_TAGS: [u16; 33] = [
    254, 255, 256, 257, 258, 259, 262, 263, 264, 265, 266, 273, 277, 278, 279, 280, 281, 284, 288,
    289, 290, 291, 292, 293, 317, 320, 322, 323, 324, 325, 338, 339, 347,
];

/// The name of a TIFF tag that is metadata, in words.
fn tiff_tag_name(tag: u16) -> String {
    match tag {
        270 => "ImageDescription".into(),
        271 => "Make".into(),
        272 => "Model".into(),
        274 => "Orientation".into(),
        282 | 283 | 296 => "resolution".into(),
        305 => "Software".into(),
        306 => "DateTime".into(),
        315 => "Artist".into(),
        316 => "HostComputer".into(),
        700 => "XMP".into(),
        33432 => "Copyright".into(),
        33723 => "IPTC".into(),
        34377 => "Photoshop".into(),
        34665 => "EXIF".into(),
        34853 => "GPS".into(),
        34675 => "ICC profile".into(),
        n => format!("tag {n}"),
    }
}

fn tiff_metadata(path: &Path, bytes: Vec<u8>) -> Result<ImageMetadata> {
    use tiff::decoder::Decoder;
    use tiff::tags::Tag;
    let tiff_error = |e: tiff::TiffError| Error::image(path, format!("reading the metadata: {e}"));
    let mut decoder = Decoder::new(Cursor::new(bytes)).map_err(tiff_error)?;
    let mut tags: Vec<u16> = Vec::new();
    for entry in decoder.tag_iter() {
        let (tag, _) = entry.map_err(tiff_error)?;
        tags.push(tag.to_u16());
    }
    let mut meta = ImageMetadata::default();
    for &tag in &tags {
        if TIFF_STRUCTURAL_TAGS.contains(&tag) || (529..=532).contains(&tag) {
            continue;
        }
        if tag == 34675 {
            meta.tiff_icc = Some(
                decoder
                    .get_tag_u8_vec(Tag::IccProfile)
                    .map_err(tiff_error)?,
            );
            push_name(&mut meta.carried, tiff_tag_name(tag));
        } else {
            push_name(&mut meta.not_carried, tiff_tag_name(tag));
        }
    }
    Ok(meta)
}

/// Writes `image` as [`write_image`] does, carrying `meta` (read from the input file by [`read_metadata`]) into
/// the file: see the module doc for what goes where. Pieces of another format than `info.format` are ignored.
pub fn write_image_with_metadata(
    path: impl AsRef<Path>,
    image: &RgbImage,
    info: &ImageInfo,
    meta: &ImageMetadata,
) -> Result<()> {
    let path = path.as_ref();
    let splice_jpeg = info.format == FileFormat::Jpeg && !meta.jpeg.is_empty();
    let splice_png =
        info.format == FileFormat::Png && !(meta.png_head.is_empty() && meta.png_tail.is_empty());
    let tiff_icc = meta
        .tiff_icc
        .as_deref()
        .filter(|_| info.format == FileFormat::Tiff);
    if !splice_jpeg && !splice_png && tiff_icc.is_none() {
        return write_image(path, image, info);
    }
    encodable_info(path, info)?;
    if let Some(icc) = tiff_icc {
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        let mut out = BufWriter::new(file);
        encode_image(path, image, info, Some(icc), &mut out)?;
        return out.flush().map_err(|e| Error::io(path, e));
    }
    // The encoder's file in memory, its metadata put in, then written once.
    let mut encoded = Cursor::new(Vec::new());
    encode_image(path, image, info, None, &mut encoded)?;
    let encoded = Bytes::from(encoded.into_inner());
    let reparse = |e: img_parts::Error| {
        Error::image(
            path,
            format!("adding the input's metadata to the encoded file: {e}"),
        )
    };
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = BufWriter::new(file);
    let written = if splice_jpeg {
        let mut jpeg = Jpeg::from_bytes(encoded).map_err(reparse)?;
        let segments = jpeg.segments_mut();
        // The encoder's own APP0 (JFIF) and any other metadata segment give way to the input's.
        segments.retain(|s| !is_jpeg_metadata(s.marker()));
        segments.splice(0..0, meta.jpeg.iter().cloned());
        jpeg.encoder().write_to(&mut out)
    } else {
        let mut png = Png::from_bytes(encoded).map_err(reparse)?;
        let chunks = png.chunks_mut();
        chunks.retain(|c| !png_chunk_is_carried(c.kind()));
        let first_idat = chunks
            .iter()
            .position(|c| &c.kind() == b"IDAT")
            .ok_or_else(|| Error::image(path, "the PNG encoder wrote no IDAT chunk"))?;
        chunks.splice(first_idat..first_idat, meta.png_head.iter().cloned());
        let iend = chunks
            .iter()
            .rposition(|c| &c.kind() == b"IEND")
            .unwrap_or(chunks.len());
        chunks.splice(iend..iend, meta.png_tail.iter().cloned());
        png.encoder().write_to(&mut out)
    };
    written.map_err(|e| Error::io(path, e))?;
    out.flush().map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image_file::{read_image, Encoding};

    fn gradient(width: u32, height: u32) -> RgbImage {
        let mut im = RgbImage::new(width, height);
        for y in 0..height {
            for x in 0..width {
                let v = (x + y) as f32 / (width + height) as f32;
                im.set(x, y, [v, 0.5 * v, 1.0 - v]);
            }
        }
        im
    }

    fn info(format: FileFormat) -> ImageInfo {
        ImageInfo {
            format,
            bit_depth: 8,
            channels: 3,
            encoding: Encoding::Srgb,
        }
    }

    /// A little-endian EXIF block with Make "hlr-test", Orientation 6 and FocalLength 4.5 (TIFF layout).
    fn exif_block() -> Vec<u8> {
        let mut t = b"Exif\0\0II*\0\x08\0\0\0".to_vec();
        // IFD0 at 8 (relative to the TIFF header at 6): 3 entries.
        let entries: u16 = 3;
        let ifd_len = 2 + 12 * entries as u32 + 4;
        let make_at = 8 + ifd_len;
        let rational_at = make_at + 9 + 1;
        t.extend(entries.to_le_bytes());
        // Make, ASCII, 9 bytes, at make_at.
        t.extend(271u16.to_le_bytes());
        t.extend(2u16.to_le_bytes());
        t.extend(9u32.to_le_bytes());
        t.extend(make_at.to_le_bytes());
        // Orientation, SHORT, 1, value 6.
        t.extend(274u16.to_le_bytes());
        t.extend(3u16.to_le_bytes());
        t.extend(1u32.to_le_bytes());
        t.extend(6u32.to_le_bytes());
        // FocalLength, RATIONAL, 1, at rational_at (in IFD0 for the test's sake).
        t.extend(37386u16.to_le_bytes());
        t.extend(5u16.to_le_bytes());
        t.extend(1u32.to_le_bytes());
        t.extend(rational_at.to_le_bytes());
        t.extend(0u32.to_le_bytes());
        t.extend(b"hlr-test\0\0");
        t.extend(45u32.to_le_bytes());
        t.extend(10u32.to_le_bytes());
        t
    }

    /// A JPEG with EXIF, a two-segment ICC profile, XMP, IPTC, a comment and an Adobe segment, from `image`'s
    /// encoder and `img-parts`.
    fn jpeg_with_metadata(path: &Path) -> Vec<(u8, Vec<u8>)> {
        let mut plain = Cursor::new(Vec::new());
        encode_image(
            path,
            &gradient(40, 30),
            &info(FileFormat::Jpeg),
            None,
            &mut plain,
        )
        .unwrap();
        let mut jpeg = Jpeg::from_bytes(Bytes::from(plain.into_inner())).unwrap();
        jpeg.remove_segments_by_marker(markers::APP0);
        let mut icc1 = b"ICC_PROFILE\0\x01\x02".to_vec();
        icc1.extend((0..60000u32).map(|i| (i % 251) as u8));
        let mut icc2 = b"ICC_PROFILE\0\x02\x02".to_vec();
        icc2.extend((0..5000u32).map(|i| (i % 13) as u8));
        let segs: Vec<(u8, Vec<u8>)> = vec![
            (markers::APP1, exif_block()),
            (markers::APP2, icc1),
            (markers::APP2, icc2),
            (
                markers::APP1,
                b"http://ns.adobe.com/xap/1.0/\0<x:xmpmeta xmlns:x=\"adobe:ns:meta/\"/>".to_vec(),
            ),
            (
                markers::APP13,
                b"Photoshop 3.0\08BIM\x04\x04\0\0\0\0\0\0".to_vec(),
            ),
            (markers::COM, b"a comment".to_vec()),
        ];
        let mut all = segs.clone();
        all.push((markers::APP14, b"Adobe\0\x64\0\0\0\0\0".to_vec()));
        for (i, (m, c)) in all.iter().enumerate() {
            jpeg.segments_mut().insert(
                i,
                JpegSegment::new_with_contents(*m, Bytes::from(c.clone())),
            );
        }
        let mut f = File::create(path).unwrap();
        jpeg.encoder().write_to(&mut f).unwrap();
        segs
    }

    fn jpeg_metadata_segments(path: &Path) -> Vec<(u8, Vec<u8>)> {
        let jpeg = Jpeg::from_bytes(Bytes::from(std::fs::read(path).unwrap())).unwrap();
        jpeg.segments()
            .iter()
            .filter(|s| is_jpeg_metadata(s.marker()))
            .map(|s| (s.marker(), s.contents().to_vec()))
            .collect()
    }

    #[test]
    fn jpeg_exif_icc_xmp_iptc_and_comment_are_kept_byte_for_byte() {
        let t = tempfile::tempdir().unwrap();
        let input = t.path().join("in.jpg");
        let expected = jpeg_with_metadata(&input);
        let meta = read_metadata(&input).unwrap();
        assert_eq!(
            meta.carried(),
            ["EXIF", "ICC profile", "XMP", "IPTC", "comment"]
        );
        assert!(meta.not_carried().is_empty(), "{:?}", meta.not_carried());
        let (image, info) = read_image(&input, Encoding::Srgb).unwrap();
        let out = t.path().join("out.jpg");
        write_image_with_metadata(&out, &image, &info, &meta).unwrap();
        // The same segments in the same order, nothing else (no Adobe, no encoder JFIF), and the pixels decode.
        assert_eq!(jpeg_metadata_segments(&out), expected);
        let (back, _) = read_image(&out, Encoding::Srgb).unwrap();
        assert_eq!((back.width, back.height), (40, 30));
        let err: f32 = back
            .data
            .iter()
            .zip(&image.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(err < 0.1, "{err}");
        // `image` itself finds the ICC profile (both segments joined) and the EXIF orientation.
        let mut dec = image::ImageReader::open(&out)
            .unwrap()
            .with_guessed_format()
            .unwrap()
            .into_decoder()
            .unwrap();
        use image::ImageDecoder;
        let icc = dec.icc_profile().unwrap().unwrap();
        assert_eq!(icc.len(), 65000);
        assert_eq!(
            dec.orientation().unwrap(),
            image::metadata::Orientation::Rotate90
        );
    }

    #[test]
    fn jpeg_mpf_is_named_as_not_carried() {
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("mpf.jpg");
        let mut plain = Cursor::new(Vec::new());
        encode_image(
            &p,
            &gradient(8, 8),
            &info(FileFormat::Jpeg),
            None,
            &mut plain,
        )
        .unwrap();
        let mut jpeg = Jpeg::from_bytes(Bytes::from(plain.into_inner())).unwrap();
        jpeg.segments_mut().insert(
            1,
            JpegSegment::new_with_contents(markers::APP2, Bytes::from_static(b"MPF\0MM\0*")),
        );
        jpeg.encoder().write_to(File::create(&p).unwrap()).unwrap();
        let meta = read_metadata(&p).unwrap();
        assert_eq!(meta.carried(), ["JFIF"]);
        assert_eq!(meta.not_carried(), ["MPF secondary images"]);
    }

    #[test]
    fn png_colour_and_text_chunks_are_kept_where_they_were() {
        let t = tempfile::tempdir().unwrap();
        let input = t.path().join("in.png");
        write_image(&input, &gradient(20, 10), &info(FileFormat::Png)).unwrap();
        let mut png = Png::from_bytes(Bytes::from(std::fs::read(&input).unwrap())).unwrap();
        let head: Vec<([u8; 4], Vec<u8>)> = vec![
            (*b"gAMA", 45455u32.to_be_bytes().to_vec()),
            (*b"cHRM", (0..32u8).collect()),
            (*b"iCCP", b"sRGB\0\0\x78\x9c\x03\0\0\0\0\x01".to_vec()),
            (*b"pHYs", b"\0\0\x0b\x13\0\0\x0b\x13\x01".to_vec()),
            (*b"eXIf", exif_block()[6..].to_vec()),
            (*b"tEXt", b"Author\0hlr test".to_vec()),
            (*b"tIME", b"\x07\xea\x0c\x18\x0c\0\0".to_vec()),
        ];
        let tail: Vec<([u8; 4], Vec<u8>)> = vec![
            (*b"iTXt", b"Comment\0\0\0\0\0after the data".to_vec()),
            (*b"zTXt", b"Title\0\0\x78\x9c\x03\0\0\0\0\x01".to_vec()),
        ];
        let chunks = png.chunks_mut();
        for (i, (k, c)) in head.iter().enumerate() {
            chunks.insert(1 + i, PngChunk::new(*k, Bytes::from(c.clone())));
        }
        let iend = chunks.len() - 1;
        for (i, (k, c)) in tail.iter().enumerate() {
            chunks.insert(iend + i, PngChunk::new(*k, Bytes::from(c.clone())));
        }
        png.encoder()
            .write_to(File::create(&input).unwrap())
            .unwrap();

        let meta = read_metadata(&input).unwrap();
        let (image, info) = read_image(&input, Encoding::Srgb).unwrap();
        let out = t.path().join("out.png");
        write_image_with_metadata(&out, &image, &info, &meta).unwrap();
        let got = Png::from_bytes(Bytes::from(std::fs::read(&out).unwrap())).unwrap();
        let kinds: Vec<[u8; 4]> = got.chunks().iter().map(|c| c.kind()).collect();
        let idat = kinds.iter().position(|k| k == b"IDAT").unwrap();
        let before: Vec<([u8; 4], Vec<u8>)> = got.chunks()[..idat]
            .iter()
            .filter(|c| &c.kind() != b"IHDR")
            .map(|c| (c.kind(), c.contents().to_vec()))
            .collect();
        let after: Vec<([u8; 4], Vec<u8>)> = got.chunks()[idat..]
            .iter()
            .filter(|c| &c.kind() != b"IDAT" && &c.kind() != b"IEND")
            .map(|c| (c.kind(), c.contents().to_vec()))
            .collect();
        // tIME (the old file's modification time) is the one chunk left out.
        assert_eq!(before, head[..6].to_vec());
        assert_eq!(after, tail);
        // Same pixels: PNG is lossless.
        let (back, _) = read_image(&out, Encoding::Srgb).unwrap();
        assert_eq!(back.data, image.data);
    }

    #[test]
    fn files_without_metadata_are_written_as_before() {
        let t = tempfile::tempdir().unwrap();
        for (name, format) in [
            ("a.png", FileFormat::Png),
            ("a.jpg", FileFormat::Jpeg),
            ("a.tif", FileFormat::Tiff),
        ] {
            let input = t.path().join(name);
            write_image(&input, &gradient(9, 7), &info(format)).unwrap();
            let meta = read_metadata(&input).unwrap();
            let out = t.path().join(format!("out-{name}"));
            write_image_with_metadata(&out, &gradient(9, 7), &info(format), &meta).unwrap();
            assert_eq!(
                std::fs::read(&out).unwrap(),
                std::fs::read(&input).unwrap(),
                "{name}"
            );
        }
    }

    #[test]
    fn tiff_keeps_its_icc_profile_and_names_the_tags_it_cannot_keep() {
        let t = tempfile::tempdir().unwrap();
        let input = t.path().join("in.tif");
        {
            use tiff::encoder::{colortype::RGB8, TiffEncoder};
            use tiff::tags::Tag;
            let mut enc = TiffEncoder::new(File::create(&input).unwrap()).unwrap();
            let mut im = enc.new_image::<RGB8>(4, 2).unwrap();
            im.encoder()
                .write_tag(Tag::IccProfile, &[1u8, 2, 3, 4, 5][..])
                .unwrap();
            im.encoder().write_tag(Tag::Make, "hlr-test").unwrap();
            im.encoder().write_tag(Tag::Orientation, 6u16).unwrap();
            im.write_data(&[100u8; 24]).unwrap();
        }
        let meta = read_metadata(&input).unwrap();
        assert_eq!(meta.carried(), ["ICC profile"]);
        assert!(
            meta.not_carried().contains(&"Make".to_string()),
            "{:?}",
            meta.not_carried()
        );
        assert!(meta.not_carried().contains(&"Orientation".to_string()));
        let (image, info) = read_image(&input, Encoding::Srgb).unwrap();
        let out = t.path().join("out.tif");
        write_image_with_metadata(&out, &image, &info, &meta).unwrap();
        let mut dec = tiff::decoder::Decoder::new(File::open(&out).unwrap()).unwrap();
        assert_eq!(
            dec.get_tag_u8_vec(tiff::tags::Tag::IccProfile).unwrap(),
            [1, 2, 3, 4, 5]
        );
        let (back, _) = read_image(&out, Encoding::Srgb).unwrap();
        assert_eq!(back.data, image.data);
    }

    #[test]
    fn other_files_have_none_and_broken_containers_name_the_file() {
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("x.bin");
        std::fs::write(&p, b"not an image").unwrap();
        assert!(read_metadata(&p).unwrap().is_empty());
        let j = t.path().join("cut.jpg");
        std::fs::write(&j, [0xFF, 0xD8, 0xFF, 0xE1, 0x40, 0x00, b'E']).unwrap();
        let e = read_metadata(&j).unwrap_err().to_string();
        assert!(e.contains("cut.jpg") && e.contains("metadata"), "{e}");
    }
}
