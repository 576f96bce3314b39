//! Whether an image file is whole: the check `hlr run` makes of every input before it writes anything.
//!
//! The decoders hlr reads with are lenient where a viewer should be: `image`'s JPEG decoder (zune-jpeg, not in
//! strict mode) decodes a truncated file or one with corrupt entropy-coded data into an image whose missing
//! part is a flat grey, with no error. A stage whose output the next COLMAP pass reads instead of the original
//! must not do that silently, so each file is checked first, as cheaply as its format allows:
//!
//! - PNG: every chunk is walked and its CRC-32 checked (a truncated file ends inside a chunk or before `IEND`;
//!   corrupt data fails its chunk's CRC), with no decompression.
//! - JPEG: the marker structure is walked up to the end-of-image marker (a truncated file has none), and a
//!   sequential (baseline) file's compressed data is walked block by block without reconstructing a pixel:
//!   every Huffman code valid, no block past its 64 coefficients, the restart markers where they belong, and
//!   each scan's data ending exactly with its last block. JPEG carries no checksum, and Huffman codes fall
//!   back into step a few codes after a corrupt stretch, so the ends are what gives corruption away: the
//!   blocks then end before or after the data does. A progressive file is decoded once by zune-jpeg in strict
//!   mode instead (it refuses invalid codes, a premature end and stray markers), its pixels dropped.
//! - TIFF: decoded once through the same reader as the run (its strips or tiles must all be there), pixels
//!   dropped.
//!
//! Other files (EXR, or what is not an image) pass here; the header reader and the decoder judge them.

use std::path::Path;

use crate::error::{Error, Result};

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Checks that the image file at `path` is whole (see the module doc): [`Error::Damaged`] naming the file and
/// what is wrong where it is truncated or corrupt, [`Error::Io`] where it cannot be read.
pub fn check_image_integrity(path: impl AsRef<Path>) -> Result<()> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let damaged = |what: String| Error::Damaged {
        path: path.to_path_buf(),
        what,
    };
    if bytes.starts_with(&PNG_SIGNATURE) {
        png_problem(&bytes).map_or(Ok(()), |w| Err(damaged(w)))
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        jpeg_problem(&bytes).map_or(Ok(()), |w| Err(damaged(w)))
    } else if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        drop(bytes);
        match crate::image_file::read_image_stored(path, crate::image_file::Encoding::Linear) {
            Ok(_) => Ok(()),
            Err(Error::Image { msg, .. }) => {
                Err(damaged(format!("the TIFF does not decode: {msg}")))
            }
            Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::UnexpectedEof => {
                Err(damaged(format!(
                    "truncated: the TIFF's image data is cut short ({source})"
                )))
            }
            Err(e) => Err(e),
        }
    } else {
        Ok(())
    }
}

/// What is wrong with a PNG file's chunks, if anything.
fn png_problem(bytes: &[u8]) -> Option<String> {
    let len = bytes.len();
    let mut at = PNG_SIGNATURE.len();
    let mut first = true;
    let mut idat = false;
    loop {
        if at + 8 > len {
            return Some(format!(
                "truncated: the file ends at byte {len} before the PNG's end chunk (IEND)"
            ));
        }
        let size =
            u32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]) as usize;
        let kind = &bytes[at + 4..at + 8];
        let name = String::from_utf8_lossy(kind).into_owned();
        let end = at.checked_add(12).and_then(|e| e.checked_add(size));
        let Some(end) = end.filter(|&e| e <= len) else {
            return Some(format!(
                "truncated: the file ends at byte {len}, inside chunk {name} (at byte {at}, {size} bytes of data)"
            ));
        };
        if first && kind != b"IHDR" {
            return Some(format!("the first chunk is {name}, not IHDR"));
        }
        first = false;
        let stored = u32::from_be_bytes([
            bytes[end - 4],
            bytes[end - 3],
            bytes[end - 2],
            bytes[end - 1],
        ]);
        if crc32fast::hash(&bytes[at + 4..end - 4]) != stored {
            return Some(format!(
                "chunk {name} at byte {at} is corrupt (its CRC does not match its content)"
            ));
        }
        idat |= kind == b"IDAT";
        if kind == b"IEND" {
            return (!idat).then(|| "the PNG has no image data (IDAT)".to_string());
        }
        at = end;
    }
}

/// What is wrong with a JPEG file, if anything: its marker structure and, for a sequential (baseline) JPEG,
/// its compressed data walked block by block ([`jpeg_walk`]); a progressive one is decoded by zune-jpeg in
/// strict mode instead.
fn jpeg_problem(bytes: &[u8]) -> Option<String> {
    match jpeg_walk(bytes) {
        Err(problem) => Some(problem),
        Ok(JpegWalk::Checked) => None,
        Ok(JpegWalk::NeedsDecode) => {
            use zune_core::bytestream::ZCursor;
            use zune_core::options::DecoderOptions;
            let options = DecoderOptions::default()
                .set_strict_mode(true)
                .set_max_width(usize::MAX)
                .set_max_height(usize::MAX);
            let mut decoder =
                zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
            decoder
                .decode()
                .err()
                .map(|e| format!("the JPEG's compressed image data is corrupt: {e:?}"))
        }
    }
}

/// How far [`jpeg_walk`] could check a file.
#[derive(Debug, PartialEq, Eq)]
enum JpegWalk {
    /// Every scan's compressed data was walked and found whole.
    Checked,
    /// The markers are whole, but the scans are not of a kind the walk reads (progressive, arithmetic, lossless).
    NeedsDecode,
}

/// A Huffman table of a JPEG (Annex C of the standard), with a 9-bit look-up for the short codes.
struct Huffman {
    /// Per code length 1..=16: the largest code of that length (-1: none), and the first code's index.
    max_code: [i32; 17],
    min_code: [i32; 17],
    first_index: [usize; 17],
    values: Vec<u8>,
    /// For the next 9 bits: (code length, value) of a code of at most 9 bits, length 0 otherwise.
    fast: Vec<(u8, u8)>,
}

const FAST_BITS: u32 = 9;

impl Huffman {
    fn new(counts: &[u8; 16], values: Vec<u8>) -> std::result::Result<Huffman, String> {
        let mut max_code = [-1i32; 17];
        let mut min_code = [0i32; 17];
        let mut first_index = [0usize; 17];
        let mut fast = vec![(0u8, 0u8); 1 << FAST_BITS];
        let mut code: u32 = 0;
        let mut k = 0usize;
        for len in 1..=16usize {
            let n = usize::from(counts[len - 1]);
            first_index[len] = k;
            min_code[len] = code as i32;
            for _ in 0..n {
                if code >= 1 << len {
                    return Err("a Huffman table has more codes than its code lengths allow".into());
                }
                if len as u32 <= FAST_BITS {
                    let shift = FAST_BITS - len as u32;
                    for e in (code << shift)..((code + 1) << shift) {
                        fast[e as usize] = (len as u8, values[k]);
                    }
                }
                code += 1;
                k += 1;
            }
            if n > 0 {
                max_code[len] = code as i32 - 1;
            }
            code <<= 1;
        }
        Ok(Huffman {
            max_code,
            min_code,
            first_index,
            values,
            fast,
        })
    }
}

/// The bits of one scan's compressed data (stuffed `0xFF00` bytes read as `0xFF`), up to the next marker.
struct Bits<'a> {
    data: &'a [u8],
    /// The next byte to load.
    pos: usize,
    acc: u64,
    /// Bits in `acc`, and how many of them are the file's (the rest are zeros past the marker).
    n: u32,
    real: u32,
    /// Set when the marker (or the end of the file) is reached.
    at_marker: bool,
    /// Set when a code needed more bits than the data holds before its marker.
    overrun: bool,
}

impl<'a> Bits<'a> {
    fn new(data: &'a [u8], pos: usize) -> Self {
        Bits {
            data,
            pos,
            acc: 0,
            n: 0,
            real: 0,
            at_marker: false,
            overrun: false,
        }
    }

    fn fill(&mut self) {
        while self.n <= 56 {
            let mut byte = 0u8;
            if !self.at_marker {
                match (self.data.get(self.pos), self.data.get(self.pos + 1)) {
                    (Some(0xFF), Some(0x00)) => {
                        byte = 0xFF;
                        self.pos += 2;
                        self.real += 8;
                    }
                    (Some(0xFF), _) | (None, _) => self.at_marker = true,
                    (Some(&b), _) => {
                        byte = b;
                        self.pos += 1;
                        self.real += 8;
                    }
                }
            }
            self.acc |= u64::from(byte) << (56 - self.n);
            self.n += 8;
        }
    }

    fn peek(&mut self, k: u32) -> u32 {
        if self.n < k {
            self.fill();
        }
        (self.acc >> (64 - k)) as u32
    }

    fn consume(&mut self, k: u32) {
        if k > self.real {
            self.overrun = true;
        }
        self.real = self.real.saturating_sub(k);
        self.acc <<= k;
        self.n -= k;
    }

    fn bits(&mut self, k: u32) -> u32 {
        if k == 0 {
            return 0;
        }
        let v = self.peek(k);
        self.consume(k);
        v
    }

    fn symbol(&mut self, h: &Huffman) -> std::result::Result<u8, String> {
        let (len, value) = h.fast[self.peek(FAST_BITS) as usize];
        if len > 0 {
            self.consume(u32::from(len));
            return Ok(value);
        }
        let code16 = self.peek(16) as i32;
        for len in 1..=16usize {
            let code = code16 >> (16 - len);
            if h.max_code[len] >= code {
                self.consume(len as u32);
                let i = h.first_index[len] + (code - h.min_code[len]) as usize;
                return h
                    .values
                    .get(i)
                    .copied()
                    .ok_or_else(|| "an invalid Huffman code".to_string());
            }
        }
        Err("an invalid Huffman code".into())
    }

    /// Whole bytes of data left before the marker once the bits of the current byte (padding) are dropped,
    /// and where the marker starts.
    fn leftover(&self) -> (usize, usize) {
        let mut extra = (self.real / 8) as usize;
        let mut at = self.pos;
        if !self.at_marker {
            loop {
                match (self.data.get(at), self.data.get(at + 1)) {
                    (Some(0xFF), Some(0x00)) => {
                        at += 2;
                        extra += 1;
                    }
                    (Some(0xFF), _) | (None, _) => break,
                    (Some(_), _) => {
                        at += 1;
                        extra += 1;
                    }
                }
            }
        }
        (extra, at)
    }
}

/// One component of a JPEG frame: id, sampling factors.
#[derive(Clone, Copy)]
struct FrameComponent {
    id: u8,
    h: usize,
    v: usize,
}

/// A JPEG frame as its SOF segment gives it.
struct Frame {
    /// Sequential Huffman coding (SOF0, SOF1): the kind [`jpeg_walk`] reads.
    sequential: bool,
    /// Huffman coding the walk does not read but zune-jpeg decodes (progressive, or a sequential frame of
    /// a shape the walk leaves alone): checked by a strict decode. Other kinds (arithmetic coding, lossless,
    /// hierarchical) are left to the decoder, which reports them as not supported.
    decodable: bool,
    width: usize,
    height: usize,
    components: Vec<FrameComponent>,
}

/// Walks a JPEG file: its marker segments (each length within the file), up to its end-of-image marker, and for
/// a sequential Huffman-coded frame every scan's compressed data, block by block: every Huffman code valid, no
/// block's coefficients past 64, every restart marker where the restart interval puts it, and each scan's data
/// ending exactly with its last block (a scan that runs out early, or that has bytes left after its last block,
/// is corrupt: the check libjpeg reports as "premature end of data segment" and "extraneous bytes"). The
/// pixels are not reconstructed (no dequantisation, no inverse DCT, no colour conversion).
fn jpeg_walk(bytes: &[u8]) -> std::result::Result<JpegWalk, String> {
    let len = bytes.len();
    let mut at = 2; // after SOI
    let mut scans = 0;
    let mut dc: [Option<Huffman>; 4] = [None, None, None, None];
    let mut ac: [Option<Huffman>; 4] = [None, None, None, None];
    let mut frame: Option<Frame> = None;
    let mut restart_interval = 0usize;
    let mut walked = true;
    loop {
        while at + 1 < len && bytes[at] == 0xFF && bytes[at + 1] == 0xFF {
            at += 1;
        }
        if at + 2 > len {
            return Err(format!(
                "truncated: the file ends at byte {len} without the JPEG's end-of-image marker"
            ));
        }
        if bytes[at] != 0xFF {
            return Err(format!(
                "expected a JPEG marker at byte {at}, found 0x{:02X}",
                bytes[at]
            ));
        }
        let marker = bytes[at + 1];
        at += 2;
        match marker {
            0xD9 => {
                if scans == 0 {
                    return Err("the JPEG has no image data (no scan)".into());
                }
                return Ok(if walked {
                    JpegWalk::Checked
                } else {
                    JpegWalk::NeedsDecode
                });
            }
            0xD0..=0xD7 | 0x01 => continue,
            _ => {}
        }
        if at + 2 > len {
            return Err(format!(
                "truncated: the file ends at byte {len}, inside the header of marker 0xFF{marker:02X}"
            ));
        }
        let size = usize::from(u16::from_be_bytes([bytes[at], bytes[at + 1]]));
        if size < 2 || at + size > len {
            return Err(format!(
                "truncated: the file ends at byte {len}, inside segment 0xFF{marker:02X} at byte {} ({size} bytes)",
                at - 2
            ));
        }
        let seg = &bytes[at + 2..at + size];
        let seg_at = at - 2;
        let bad_segment = || format!("segment 0xFF{marker:02X} at byte {seg_at} is malformed");
        at += size;
        match marker {
            0xC4 => {
                let mut s = seg;
                while !s.is_empty() {
                    if s.len() < 17 {
                        return Err(bad_segment());
                    }
                    let (class, id) = (s[0] >> 4, usize::from(s[0] & 15));
                    let mut counts = [0u8; 16];
                    counts.copy_from_slice(&s[1..17]);
                    let total: usize = counts.iter().map(|&c| usize::from(c)).sum();
                    if id > 3 || class > 1 || s.len() < 17 + total {
                        return Err(bad_segment());
                    }
                    let table = Huffman::new(&counts, s[17..17 + total].to_vec())?;
                    if class == 0 {
                        dc[id] = Some(table);
                    } else {
                        ac[id] = Some(table);
                    }
                    s = &s[17 + total..];
                }
            }
            0xDD => {
                if seg.len() < 2 {
                    return Err(bad_segment());
                }
                restart_interval = usize::from(u16::from_be_bytes([seg[0], seg[1]]));
            }
            0xC0..=0xCF if marker != 0xC4 && marker != 0xC8 && marker != 0xCC => {
                if seg.len() < 6 {
                    return Err(bad_segment());
                }
                let n = usize::from(seg[5]);
                if seg.len() < 6 + 3 * n || n == 0 {
                    return Err(bad_segment());
                }
                let components = (0..n)
                    .map(|i| FrameComponent {
                        id: seg[6 + 3 * i],
                        h: usize::from(seg[7 + 3 * i] >> 4),
                        v: usize::from(seg[7 + 3 * i] & 15),
                    })
                    .collect::<Vec<_>>();
                let height = usize::from(u16::from_be_bytes([seg[1], seg[2]]));
                let sampling_ok = components
                    .iter()
                    .all(|c| (1..=4).contains(&c.h) && (1..=4).contains(&c.v));
                let sequential = matches!(marker, 0xC0 | 0xC1) && height > 0 && sampling_ok;
                frame = Some(Frame {
                    sequential,
                    decodable: !sequential && matches!(marker, 0xC0 | 0xC1 | 0xC2),
                    width: usize::from(u16::from_be_bytes([seg[3], seg[4]])),
                    height,
                    components,
                });
            }
            0xDA => {
                scans += 1;
                match frame.as_ref().filter(|f| f.sequential) {
                    Some(f) => {
                        let end = walk_scan(bytes, at, seg, f, &dc, &ac, restart_interval)
                            .map_err(|what| {
                                if what.starts_with("truncated") {
                                    format!("{what} (scan {scans})")
                                } else {
                                    format!(
                                        "the compressed image data of scan {scans} is corrupt: {what}"
                                    )
                                }
                            })?;
                        at = end;
                    }
                    None => {
                        if frame.as_ref().is_none_or(|f| f.decodable) {
                            walked = false;
                        }
                        at = skip_entropy(bytes, at).ok_or_else(|| {
                            format!(
                                "truncated: the file ends at byte {len}, inside the compressed image data of scan {scans}, without the JPEG's end-of-image marker"
                            )
                        })?;
                    }
                }
            }
            _ => {}
        }
    }
}

/// The position of the first marker at or after `at` in compressed data (stuffed bytes and restart markers
/// skipped), `None` where the file ends first.
fn skip_entropy(bytes: &[u8], mut at: usize) -> Option<usize> {
    loop {
        let i = bytes[at..].iter().position(|&b| b == 0xFF)?;
        at += i;
        match bytes.get(at + 1)? {
            0x00 | 0xD0..=0xD7 => at += 2,
            _ => return Some(at),
        }
    }
}

/// Walks one sequential scan whose data starts at `at` (see [`jpeg_walk`]); returns where its data ends (the
/// next marker), or what is wrong.
fn walk_scan(
    bytes: &[u8],
    at: usize,
    sos: &[u8],
    frame: &Frame,
    dc: &[Option<Huffman>; 4],
    ac: &[Option<Huffman>; 4],
    restart_interval: usize,
) -> std::result::Result<usize, String> {
    let len = bytes.len();
    let ns = usize::from(*sos.first().ok_or("a malformed scan header")?);
    if ns == 0 || sos.len() < 1 + 2 * ns + 3 {
        return Err("a malformed scan header".into());
    }
    let h_max = frame.components.iter().map(|c| c.h).max().unwrap_or(1);
    let v_max = frame.components.iter().map(|c| c.v).max().unwrap_or(1);
    // Per component of the scan: its blocks per unit (MCU) and its tables.
    let mut parts = Vec::with_capacity(ns);
    for i in 0..ns {
        let id = sos[1 + 2 * i];
        let tables = sos[2 + 2 * i];
        let c = frame
            .components
            .iter()
            .find(|c| c.id == id)
            .ok_or_else(|| format!("the scan names component {id}, which the frame lacks"))?;
        let (td, ta) = (usize::from(tables >> 4), usize::from(tables & 15));
        let d = dc
            .get(td)
            .and_then(Option::as_ref)
            .ok_or_else(|| format!("the scan uses DC Huffman table {td}, which is not defined"))?;
        let a = ac
            .get(ta)
            .and_then(Option::as_ref)
            .ok_or_else(|| format!("the scan uses AC Huffman table {ta}, which is not defined"))?;
        let blocks = if ns == 1 { 1 } else { c.h * c.v };
        parts.push((blocks, d, a, *c));
    }
    let units = if ns == 1 {
        let c = parts[0].3;
        let w = (frame.width * c.h).div_ceil(h_max).div_ceil(8);
        let h = (frame.height * c.v).div_ceil(v_max).div_ceil(8);
        w * h
    } else {
        frame.width.div_ceil(8 * h_max) * frame.height.div_ceil(8 * v_max)
    };
    let mut bits = Bits::new(bytes, at);
    let mut next_rst = 0u8;
    for unit in 0..units {
        if restart_interval > 0 && unit > 0 && unit % restart_interval == 0 {
            let marker_at = end_of_interval(&bits, unit)?;
            match bytes.get(marker_at + 1) {
                Some(&m) if m == 0xD0 + next_rst => {}
                Some(&m) => {
                    return Err(format!(
                        "expected restart marker RST{next_rst} at byte {marker_at}, found marker 0xFF{m:02X}"
                    ))
                }
                None => {
                    return Err(format!(
                        "truncated: the file ends at byte {len}, inside the compressed image data"
                    ))
                }
            }
            next_rst = (next_rst + 1) % 8;
            bits = Bits::new(bytes, marker_at + 2);
        }
        for &(blocks, d, a, _) in &parts {
            for _ in 0..blocks {
                let s = u32::from(bits.symbol(d)?);
                if s > 16 {
                    return Err("a DC difference of an invalid size".into());
                }
                bits.bits(s);
                let mut k = 1usize;
                while k < 64 {
                    let rs = bits.symbol(a)?;
                    let (r, s) = (usize::from(rs >> 4), u32::from(rs & 15));
                    if s == 0 {
                        if r != 15 {
                            break;
                        }
                        k += 16;
                        if k > 64 {
                            return Err("a block's coefficients run past its 64".into());
                        }
                        continue;
                    }
                    k += r;
                    if k > 63 {
                        return Err("a block's coefficients run past its 64".into());
                    }
                    bits.bits(s);
                    k += 1;
                }
                if bits.overrun {
                    break;
                }
            }
        }
        if bits.overrun {
            break;
        }
    }
    end_of_interval(&bits, units)
}

/// Checks that the data read so far ends where its blocks end: no bits needed past the marker, no whole byte
/// left before it. Returns where the marker is.
fn end_of_interval(bits: &Bits<'_>, unit: usize) -> std::result::Result<usize, String> {
    if bits.overrun {
        return Err(if bits.pos >= bits.data.len() {
            format!(
                "truncated: the file ends at byte {} inside the compressed image data",
                bits.data.len()
            )
        } else {
            format!("it ends (at byte {}) before its blocks do", bits.pos)
        });
    }
    let (extra, marker_at) = bits.leftover();
    if marker_at >= bits.data.len() {
        return Err(format!(
            "truncated: the file ends at byte {}, inside the compressed image data",
            bits.data.len()
        ));
    }
    if extra > 0 {
        return Err(format!(
            "{extra} bytes are left before the marker at byte {marker_at}, after the blocks of its {unit} units"
        ));
    }
    Ok(marker_at)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image_file::{write_image, Encoding, FileFormat, ImageInfo, RgbImage};

    fn texture(width: u32, height: u32) -> RgbImage {
        let mut img = RgbImage::new(width, height);
        let mut s = 12345u32;
        for y in 0..height {
            for x in 0..width {
                s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
                let n = (s >> 16) as f32 / 65536.0;
                img.set(x, y, [n, (x as f32 / width as f32), 0.5 * n + 0.2]);
            }
        }
        img
    }

    fn written(dir: &Path, name: &str, format: FileFormat, bit_depth: u8) -> Vec<u8> {
        let path = dir.join(name);
        let info = ImageInfo {
            format,
            bit_depth,
            channels: 3,
            encoding: Encoding::Srgb,
        };
        write_image(&path, &texture(96, 80), &info).unwrap();
        std::fs::read(&path).unwrap()
    }

    fn problem(dir: &Path, name: &str, bytes: &[u8]) -> String {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        match check_image_integrity(&p) {
            Err(e @ Error::Damaged { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains(name), "{msg}");
                msg
            }
            other => panic!("{name}: expected damage, got {other:?}"),
        }
    }

    #[test]
    fn whole_files_pass_and_cut_ones_are_damaged() {
        let t = tempfile::tempdir().unwrap();
        for (name, format, depth) in [
            ("a.png", FileFormat::Png, 8),
            ("a16.png", FileFormat::Png, 16),
            ("a.jpg", FileFormat::Jpeg, 8),
            ("a.tif", FileFormat::Tiff, 8),
        ] {
            let bytes = written(t.path(), name, format, depth);
            check_image_integrity(t.path().join(name)).unwrap();
            for cut in [bytes.len() - 1, bytes.len() * 2 / 3, bytes.len() / 3, 30] {
                let msg = problem(t.path(), &format!("cut-{cut}-{name}"), &bytes[..cut]);
                assert!(msg.contains("truncated") || msg.contains("decode"), "{msg}");
            }
        }
    }

    #[test]
    fn corrupt_data_is_damaged() {
        let t = tempfile::tempdir().unwrap();
        let png = written(t.path(), "a.png", FileFormat::Png, 8);
        let mut bad = png.clone();
        let mid = bad.len() / 2;
        bad[mid] ^= 0x5A;
        assert!(problem(t.path(), "flip.png", &bad).contains("CRC"));

        let jpg = written(t.path(), "a.jpg", FileFormat::Jpeg, 8);
        let sos = jpg.windows(2).position(|w| w == [0xFF, 0xDA]).unwrap();
        let start = sos + 2 + usize::from(u16::from_be_bytes([jpg[sos + 2], jpg[sos + 3]]));
        let end = jpg.len() - 2;
        // Bytes of the entropy-coded data replaced by others that keep the marker structure (no 0xFF).
        let mut bad = jpg.clone();
        let mut s = 7u32;
        for b in &mut bad[start + (end - start) / 3..start + (end - start) / 2] {
            s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
            *b = ((s >> 16) % 255) as u8;
        }
        assert!(skip_entropy(&bad, start).is_some());
        let msg = problem(t.path(), "entropy.jpg", &bad);
        assert!(msg.contains("corrupt"), "{msg}");
    }

    #[test]
    fn other_files_are_left_to_the_decoder() {
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("note.txt");
        std::fs::write(&p, b"not an image").unwrap();
        check_image_integrity(&p).unwrap();
        assert!(matches!(
            check_image_integrity(t.path().join("missing.png")),
            Err(Error::Io { .. })
        ));
    }
}
