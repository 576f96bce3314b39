//! Image files in and out of linear RGB: 8/16-bit PNG, JPEG, 8/16/32-bit TIFF (through `image`) and float EXR
//! (through `exr`).
//!
//! The method is linear in radiance, so every image is decoded to linear `f32` RGB on read and encoded back on
//! write, in the input's own format, bit depth and channel count ([`ImageInfo`] carries them from
//! [`read_image`] to [`write_image`]). A caller that holds many full-resolution images reads them with
//! [`read_image_stored`] instead: the code values as stored, decoded pixel by pixel through a table
//! ([`StoredImage`], a quarter of the memory for 8-bit files). Integer pixels are sRGB-encoded unless the caller says
//! [`Encoding::Linear`] (embedded gamma or ICC profiles are not interpreted); float pixels (EXR, 32-bit TIFF)
//! are always linear. Grey images become RGB with three equal channels; alpha is dropped on read, and written
//! back fully opaque.
//!
//! The format is recognised from the file's first bytes, not its extension. Decoding is bounded: at most
//! [`MAX_PIXELS`] pixels, and `image`'s decoders may allocate at most [`MAX_DECODE_BYTES`], so a corrupt header
//! claiming a gigantic image fails instead of exhausting memory.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

use image::{DynamicImage, ImageBuffer, ImageFormat, ImageReader, Limits};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::srgb::{srgb16_from_linear, srgb8_encoder, unit_to_code};

/// The most pixels one image may have (2^28, about 268 megapixels: 3.2 GB as linear RGB `f32`).
pub const MAX_PIXELS: u64 = 1 << 28;

/// The most memory `image`'s decoders may allocate for one file (2 GiB: a 16-bit RGBA image of 268 Mpx).
pub const MAX_DECODE_BYTES: u64 = 2 << 30;

/// JPEG quality of [`write_image`] (the `image` crate's 1..=100 scale, 4:4:4 chroma). 98, not 95: a stage
/// that leaves most pixels as they were must not change them by re-encoding. On the 640 × 480 photographs of
/// `shared/real/bundler_et` a re-encode changes pixels by 0.47/255 on average at 98 against 1.10/255 at 95 (no
/// pixel by more than 8/255 at 98; 0.04 % at 95), for files 1.35 times the size.
pub const JPEG_QUALITY: u8 = 98;

/// The first four bytes of every OpenEXR file.
const EXR_MAGIC: [u8; 4] = [0x76, 0x2f, 0x31, 0x01];

/// A linear-light RGB image: `f32` values, interleaved `r g b`, row-major, top row first.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `3 * width * height` values; pixel `(x, y)` starts at `3 * (y * width + x)`.
    pub data: Vec<f32>,
}

impl RgbImage {
    /// A black image of the given size.
    pub fn new(width: u32, height: u32) -> Self {
        RgbImage {
            width,
            height,
            data: vec![0.0; 3 * width as usize * height as usize],
        }
    }

    /// Where pixel `(x, y)` starts in `data`.
    ///
    /// # Panics
    /// If `(x, y)` is outside the image: a caller's bug, never input data.
    fn offset(&self, x: u32, y: u32) -> usize {
        assert!(
            x < self.width && y < self.height,
            "pixel ({x}, {y}) outside a {}x{} image",
            self.width,
            self.height
        );
        3 * (y as usize * self.width as usize + x as usize)
    }

    /// The linear RGB value of pixel `(x, y)` (column `x` from the left, row `y` from the top).
    ///
    /// # Panics
    /// If `(x, y)` is outside the image.
    pub fn get(&self, x: u32, y: u32) -> [f32; 3] {
        let i = self.offset(x, y);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Sets the linear RGB value of pixel `(x, y)`.
    ///
    /// # Panics
    /// If `(x, y)` is outside the image.
    pub fn set(&mut self, x: u32, y: u32, rgb: [f32; 3]) {
        let i = self.offset(x, y);
        self.data[i..i + 3].copy_from_slice(&rgb);
    }

    /// The number of pixels, `width * height`.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// An image as its file stores it, kept compact: the integer code values (3 bytes per pixel for 8-bit files,
/// 6 for 16-bit) with the table that turns a code into linear light, or linear floats for float files. What
/// a caller that must hold many full-resolution images at once keeps instead of [`RgbImage`] (12 bytes per
/// pixel): 12 views of 24 Mpixel are 0.9 GB as 8-bit codes and 3.5 GB as floats.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    samples: StoredSamples,
    /// Linear light per code value (empty for float samples).
    table: &'static [f32],
}

/// The samples of a [`StoredImage`]: interleaved RGB, row-major, top row first.
#[derive(Debug, Clone, PartialEq)]
enum StoredSamples {
    Codes8(Vec<u8>),
    Codes16(Vec<u16>),
    Linear(Vec<f32>),
}

impl StoredImage {
    /// An image of 8-bit RGB code values (`3 × width × height`, interleaved) under `encoding`; `None` when
    /// the buffer's length does not match the size.
    pub fn from_codes8(
        width: u32,
        height: u32,
        codes: Vec<u8>,
        encoding: Encoding,
    ) -> Option<StoredImage> {
        let table = match encoding {
            Encoding::Srgb => crate::srgb::srgb8_table,
            Encoding::Linear => crate::srgb::linear8_table,
        };
        StoredImage::from_samples(
            width,
            height,
            codes.len(),
            StoredSamples::Codes8(codes),
            table,
        )
    }

    /// An image of 16-bit RGB code values (`3 × width × height`, interleaved) under `encoding`; `None` when
    /// the buffer's length does not match the size.
    pub fn from_codes16(
        width: u32,
        height: u32,
        codes: Vec<u16>,
        encoding: Encoding,
    ) -> Option<StoredImage> {
        let table = match encoding {
            Encoding::Srgb => crate::srgb::srgb16_table,
            Encoding::Linear => crate::srgb::linear16_table,
        };
        StoredImage::from_samples(
            width,
            height,
            codes.len(),
            StoredSamples::Codes16(codes),
            table,
        )
    }

    /// An image of `samples` (`len` values) decoded by the table `table` makes; `None` unless `len` is
    /// `3 × width × height` (the check and layout both code constructors share).
    fn from_samples(
        width: u32,
        height: u32,
        len: usize,
        samples: StoredSamples,
        table: fn() -> &'static [f32],
    ) -> Option<StoredImage> {
        (len == 3 * width as usize * height as usize).then(|| StoredImage {
            width,
            height,
            samples,
            table: table(),
        })
    }

    /// The linear RGB value of pixel `p` (`row * width + column`).
    ///
    /// # Panics
    /// If `p` is outside the image: a caller's bug, never input data.
    #[inline]
    pub fn rgb(&self, p: usize) -> [f32; 3] {
        let i = 3 * p;
        match &self.samples {
            StoredSamples::Codes8(c) => [0, 1, 2].map(|k| self.table[usize::from(c[i + k])]),
            StoredSamples::Codes16(c) => [0, 1, 2].map(|k| self.table[usize::from(c[i + k])]),
            StoredSamples::Linear(v) => [v[i], v[i + 1], v[i + 2]],
        }
    }

    /// The number of pixels, `width * height`.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The whole image as linear RGB floats.
    pub fn linear(&self) -> RgbImage {
        let data = match &self.samples {
            StoredSamples::Codes8(c) => c.iter().map(|&v| self.table[usize::from(v)]).collect(),
            StoredSamples::Codes16(c) => c.iter().map(|&v| self.table[usize::from(v)]).collect(),
            StoredSamples::Linear(v) => v.clone(),
        };
        RgbImage {
            width: self.width,
            height: self.height,
            data,
        }
    }

    /// The 8-bit codes (interleaved RGB) and the table from code to linear light, when the file held
    /// 8-bit integers.
    pub fn codes8(&self) -> Option<(&[u8], &'static [f32])> {
        match &self.samples {
            StoredSamples::Codes8(c) => Some((c, self.table)),
            _ => None,
        }
    }

    /// The 16-bit codes (interleaved RGB) and the table from code to linear light, when the file held
    /// 16-bit integers.
    pub fn codes16(&self) -> Option<(&[u16], &'static [f32])> {
        match &self.samples {
            StoredSamples::Codes16(c) => Some((c, self.table)),
            _ => None,
        }
    }

    /// Bytes the samples take.
    pub fn sample_bytes(&self) -> usize {
        match &self.samples {
            StoredSamples::Codes8(c) => c.len(),
            StoredSamples::Codes16(c) => 2 * c.len(),
            StoredSamples::Linear(v) => 4 * v.len(),
        }
    }
}

impl From<RgbImage> for StoredImage {
    /// Linear floats kept as they are.
    fn from(image: RgbImage) -> Self {
        StoredImage {
            width: image.width,
            height: image.height,
            samples: StoredSamples::Linear(image.data),
            table: &[],
        }
    }
}

/// How integer pixel values relate to light.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Encoding {
    /// sRGB transfer curve (IEC 61966-2-1): what cameras and COLMAP's image folders hold.
    #[default]
    Srgb,
    /// Values proportional to light (already linear; `--input-encoding linear`).
    Linear,
}

/// The container formats `hlr` reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileFormat {
    /// PNG, 8 or 16 bits.
    Png,
    /// JPEG (baseline or progressive), 8 bits.
    Jpeg,
    /// TIFF, 8 or 16 bits integer or 32 bits float.
    Tiff,
    /// OpenEXR, 16 (half) or 32 bits float.
    Exr,
}

impl FileFormat {
    /// The format a file name's extension names (case-insensitive), if any.
    pub fn from_extension(path: impl AsRef<Path>) -> Option<FileFormat> {
        let ext = path.as_ref().extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "png" => Some(FileFormat::Png),
            "jpg" | "jpeg" | "jpe" => Some(FileFormat::Jpeg),
            "tif" | "tiff" => Some(FileFormat::Tiff),
            "exr" => Some(FileFormat::Exr),
            _ => None,
        }
    }
}

/// What [`write_image`] needs to write an image back as it was read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageInfo {
    /// The container format.
    pub format: FileFormat,
    /// Bits per channel: 8 or 16 (integer, or half float for EXR), or 32 (float).
    pub bit_depth: u8,
    /// Channels in the file: 1 grey, 2 grey + alpha, 3 RGB, 4 RGBA.
    pub channels: u8,
    /// The transfer of the integer values ([`Encoding::Linear`] for float formats, whatever was asked).
    pub encoding: Encoding,
}

/// Opens `path` for reading and tells whether it starts with the EXR magic number.
fn open_and_sniff(path: &Path) -> Result<(File, bool)> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut magic = [0u8; 4];
    let mut read = 0;
    while read < magic.len() {
        match file.read(&mut magic[read..]) {
            Ok(0) => break,
            Ok(n) => read += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(Error::io(path, e)),
        }
    }
    let is_exr = read == 4 && magic == EXR_MAGIC;
    // Reopen rather than seek, so the decoder sees the file from its first byte.
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    Ok((file, is_exr))
}

/// An `image` reader over `file`, its format guessed from the content, with the decode limits set.
fn image_reader(path: &Path, file: File) -> Result<ImageReader<BufReader<File>>> {
    let mut reader = ImageReader::new(BufReader::new(file))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    let mut limits = Limits::default();
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    reader.limits(limits);
    Ok(reader)
}

/// The [`FileFormat`] of an `image` format, or an error naming what was found.
fn file_format(path: &Path, format: Option<ImageFormat>) -> Result<FileFormat> {
    match format {
        Some(ImageFormat::Png) => Ok(FileFormat::Png),
        Some(ImageFormat::Jpeg) => Ok(FileFormat::Jpeg),
        Some(ImageFormat::Tiff) => Ok(FileFormat::Tiff),
        Some(other) => Err(Error::image(
            path,
            format!("{other:?} files are not supported; hlr reads PNG, JPEG, TIFF and EXR"),
        )),
        None => Err(Error::image(
            path,
            "not a PNG, JPEG, TIFF or EXR file (unrecognised first bytes)",
        )),
    }
}

/// An error unless `width x height` is a non-empty image within [`MAX_PIXELS`].
fn check_pixel_count(path: &Path, width: u64, height: u64) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::image(
            path,
            format!("image is empty ({width}x{height})"),
        ));
    }
    if width.saturating_mul(height) > MAX_PIXELS {
        return Err(Error::image(
            path,
            format!("image is {width}x{height}, more than the {MAX_PIXELS} pixels hlr handles"),
        ));
    }
    Ok(())
}

/// An `image` error as ours: I/O failures stay I/O errors, the rest are decoding problems.
fn image_error(path: &Path, e: image::ImageError) -> Error {
    match e {
        image::ImageError::IoError(io) => Error::io(path, io),
        other => Error::image(path, other.to_string()),
    }
}

/// Interleaved RGB from interleaved samples with `channels` per pixel (grey is spread to RGB, alpha dropped).
fn rgb_samples<T: Copy>(samples: Vec<T>, channels: usize) -> Vec<T> {
    if channels == 3 {
        return samples;
    }
    let mut rgb = Vec::with_capacity(samples.len() / channels.max(1) * 3);
    for pixel in samples.chunks_exact(channels) {
        if channels >= 3 {
            rgb.extend_from_slice(&pixel[..3]);
        } else {
            rgb.extend([pixel[0]; 3]);
        }
    }
    rgb
}

/// Reads an image file into linear RGB, with what is needed to write it back the same way.
///
/// `encoding` says how integer samples relate to light; float formats ignore it and report
/// [`Encoding::Linear`]. A missing or unreadable file is [`Error::Io`]; a corrupt, truncated or unsupported
/// one is [`Error::Image`]; both name the file.
pub fn read_image(path: impl AsRef<Path>, encoding: Encoding) -> Result<(RgbImage, ImageInfo)> {
    let (stored, info) = read_image_stored(path, encoding)?;
    Ok((stored.linear(), info))
}

/// Reads an image file as [`read_image`] does, keeping the code values as stored (see [`StoredImage`]).
pub fn read_image_stored(
    path: impl AsRef<Path>,
    encoding: Encoding,
) -> Result<(StoredImage, ImageInfo)> {
    let path = path.as_ref();
    let (file, is_exr) = open_and_sniff(path)?;
    if is_exr {
        drop(file);
        let (image, info) = read_exr(path)?;
        return Ok((image.into(), info));
    }
    let reader = image_reader(path, file)?;
    let format = file_format(path, reader.format())?;
    let decoded = reader.decode().map_err(|e| image_error(path, e))?;
    let (width, height) = (decoded.width(), decoded.height());
    check_pixel_count(path, u64::from(width), u64::from(height))?;

    let (table8, table16) = match encoding {
        Encoding::Srgb => (crate::srgb::srgb8_table(), crate::srgb::srgb16_table()),
        Encoding::Linear => (crate::srgb::linear8_table(), crate::srgb::linear16_table()),
    };
    let stored = |samples: StoredSamples, table: &'static [f32]| StoredImage {
        width,
        height,
        samples,
        table,
    };
    let codes8 = |b: Vec<u8>, channels: usize| {
        stored(StoredSamples::Codes8(rgb_samples(b, channels)), table8)
    };
    let codes16 = |b: Vec<u16>, channels: usize| {
        stored(StoredSamples::Codes16(rgb_samples(b, channels)), table16)
    };
    let floats =
        |b: Vec<f32>, channels: usize| stored(StoredSamples::Linear(rgb_samples(b, channels)), &[]);
    let (bit_depth, channels, encoding) = layout_of(path, decoded.color(), encoding)?;
    let image = match decoded {
        DynamicImage::ImageLuma8(b) => codes8(b.into_raw(), 1),
        DynamicImage::ImageLumaA8(b) => codes8(b.into_raw(), 2),
        DynamicImage::ImageRgb8(b) => codes8(b.into_raw(), 3),
        DynamicImage::ImageRgba8(b) => codes8(b.into_raw(), 4),
        DynamicImage::ImageLuma16(b) => codes16(b.into_raw(), 1),
        DynamicImage::ImageLumaA16(b) => codes16(b.into_raw(), 2),
        DynamicImage::ImageRgb16(b) => codes16(b.into_raw(), 3),
        DynamicImage::ImageRgba16(b) => codes16(b.into_raw(), 4),
        DynamicImage::ImageRgb32F(b) => floats(b.into_raw(), 3),
        DynamicImage::ImageRgba32F(b) => floats(b.into_raw(), 4),
        other => {
            return Err(Error::image(
                path,
                format!("unsupported pixel layout {:?}", other.color()),
            ))
        }
    };
    let info = ImageInfo {
        format,
        bit_depth,
        channels,
        encoding,
    };
    Ok((image, info))
}

/// The bits per channel, channels and transfer [`read_image_stored`] reports for a decoded `color` layout
/// of the file `path` (an error for a layout hlr does not read). Float layouts are linear whatever
/// `encoding` says.
fn layout_of(
    path: &Path,
    color: image::ColorType,
    encoding: Encoding,
) -> Result<(u8, u8, Encoding)> {
    use image::ColorType as C;
    Ok(match color {
        C::L8 => (8, 1, encoding),
        C::La8 => (8, 2, encoding),
        C::Rgb8 => (8, 3, encoding),
        C::Rgba8 => (8, 4, encoding),
        C::L16 => (16, 1, encoding),
        C::La16 => (16, 2, encoding),
        C::Rgb16 => (16, 3, encoding),
        C::Rgba16 => (16, 4, encoding),
        C::Rgb32F => (32, 3, Encoding::Linear),
        C::Rgba32F => (32, 4, Encoding::Linear),
        _ => {
            return Err(Error::image(
                path,
                format!("unsupported pixel layout {color:?}"),
            ))
        }
    })
}

/// The width, height and [`ImageInfo`] of an image file from its header alone: what [`read_image_stored`]
/// reports of it, without decoding a pixel. A run checks every view this way before it starts and decodes
/// each image when it needs it, so that at full resolution the decoding (a quarter of a second a 24-Mpixel
/// PNG, on one thread) overlaps the work on the view before instead of coming first on its own.
pub fn read_image_header(
    path: impl AsRef<Path>,
    encoding: Encoding,
) -> Result<(u32, u32, ImageInfo)> {
    let path = path.as_ref();
    let (file, is_exr) = open_and_sniff(path)?;
    if is_exr {
        drop(file);
        return exr_size_and_info(path);
    }
    use image::ImageDecoder;
    let reader = image_reader(path, file)?;
    let format = file_format(path, reader.format())?;
    let decoder = reader.into_decoder().map_err(|e| image_error(path, e))?;
    let (width, height) = decoder.dimensions();
    check_pixel_count(path, u64::from(width), u64::from(height))?;
    let (bit_depth, channels, encoding) = layout_of(path, decoder.color_type(), encoding)?;
    let info = ImageInfo {
        format,
        bit_depth,
        channels,
        encoding,
    };
    Ok((width, height, info))
}

/// EXR pixels being collected, with the row length to place them.
struct ExrPixels {
    width: usize,
    data: Vec<f32>,
}

impl ExrPixels {
    /// Stores the RGB of the pixel at `pos`.
    fn set(&mut self, pos: exr::math::Vec2<usize>, rgb: [f32; 3]) {
        let i = 3 * (pos.y() * self.width + pos.x());
        self.data[i..i + 3].copy_from_slice(&rgb);
    }
}

/// A black buffer for an EXR layer of `resolution` (whatever channels are being read).
fn exr_pixels_for<T>(resolution: exr::math::Vec2<usize>, _channels: &T) -> ExrPixels {
    ExrPixels {
        width: resolution.width(),
        data: vec![0.0; 3 * resolution.width() * resolution.height()],
    }
}

/// An `exr` error as ours: I/O failures stay I/O errors, the rest are decoding problems (one mapping for
/// every EXR read and write).
fn error_from_exr(path: &Path, e: exr::error::Error) -> Error {
    match e {
        exr::error::Error::Io(io) => Error::io(path, io),
        other => Error::image(path, format!("EXR: {other}")),
    }
}

/// The header of the first layer of the EXR at `path` (read from the file's header only), shared by the
/// reader and [`image_dimensions`].
fn exr_header_from_file(path: &Path) -> Result<exr::meta::header::Header> {
    let meta =
        exr::meta::MetaData::read_from_file(path, false).map_err(|e| error_from_exr(path, e))?;
    meta.headers
        .into_iter()
        .next()
        .ok_or_else(|| Error::image(path, "EXR file has no layer"))
}

/// Width and height of an EXR layer as `u32`, naming the file where one does not fit.
fn dimensions_from_exr_size(path: &Path, size: exr::math::Vec2<usize>) -> Result<(u32, u32)> {
    Ok((
        u32::try_from(size.width()).map_err(|_| Error::image(path, "EXR image too wide"))?,
        u32::try_from(size.height()).map_err(|_| Error::image(path, "EXR image too tall"))?,
    ))
}

/// The RGB samples of the first valid layer of the EXR at `path`, at its largest resolution level, of the
/// channels `select` adds and collects: the one read behind both the RGB and the grey path of [`read_exr`].
fn exr_samples_from_file<C, D>(
    path: &Path,
    select: impl FnOnce(exr::image::read::specific_channels::ReadZeroChannels) -> C,
) -> Result<Vec<f32>>
where
    C: for<'s> exr::prelude::ReadChannels<'s>,
    exr::image::read::layers::ReadFirstValidLayer<C>: for<'s> exr::prelude::ReadLayers<
        's,
        Layers = exr::image::Layer<exr::image::SpecificChannels<ExrPixels, D>>,
    >,
{
    use exr::prelude::traits::*;

    let channels = select(
        read()
            .no_deep_data()
            .largest_resolution_level()
            .specific_channels(),
    );
    let image = channels
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| error_from_exr(path, e))?;
    Ok(image.layer_data.channel_data.pixels.data)
}

/// An EXR layer's bits per sample (16 where every channel is half float, else 32) and channels as
/// [`ImageInfo`] counts them: 3 or 4 (`R`, `G`, `B`, and `A`), else 1 or 2 (`Y`, and `A`).
fn exr_layout(path: &Path, header: &exr::meta::header::Header) -> Result<(u8, u8)> {
    let channels = &header.channels.list;
    let has = |name: &str| channels.iter().any(|c| c.name.eq(name));
    let bit_depth = if channels
        .iter()
        .all(|c| c.sample_type == exr::meta::attribute::SampleType::F16)
    {
        16
    } else {
        32
    };
    let alpha = u8::from(has("A"));
    if has("R") && has("G") && has("B") {
        Ok((bit_depth, 3 + alpha))
    } else if has("Y") {
        Ok((bit_depth, 1 + alpha))
    } else {
        let names: Vec<String> = channels.iter().map(|c| c.name.to_string()).collect();
        Err(Error::image(
            path,
            format!("EXR has neither R, G, B nor Y channels (it has {names:?})"),
        ))
    }
}

/// An EXR file's first layer's width and height, and the [`ImageInfo`] reading it gives, from its header.
fn exr_size_and_info(path: &Path) -> Result<(u32, u32, ImageInfo)> {
    let header = exr_header_from_file(path)?;
    let size = header.layer_size;
    check_pixel_count(path, size.width() as u64, size.height() as u64)?;
    let (width, height) = dimensions_from_exr_size(path, size)?;
    let (bit_depth, channels) = exr_layout(path, &header)?;
    let info = ImageInfo {
        format: FileFormat::Exr,
        bit_depth,
        channels,
        encoding: Encoding::Linear,
    };
    Ok((width, height, info))
}

/// Reads the first layer of an EXR file: `R`, `G`, `B` (and `A`, dropped) or a single `Y` channel.
fn read_exr(path: &Path) -> Result<(RgbImage, ImageInfo)> {
    use exr::prelude::traits::*;

    let (width, height, info) = exr_size_and_info(path)?;
    let data = if info.channels >= 3 {
        exr_samples_from_file(path, |none| {
            none.required("R")
                .required("G")
                .required("B")
                .collect_pixels(
                    exr_pixels_for,
                    |c: &mut ExrPixels, pos, (r, g, b): (f32, f32, f32)| c.set(pos, [r, g, b]),
                )
        })?
    } else {
        exr_samples_from_file(path, |none| {
            none.required("Y")
                .collect_pixels(exr_pixels_for, |c: &mut ExrPixels, pos, (y,): (f32,)| {
                    c.set(pos, [y, y, y])
                })
        })?
    };
    if data.len() != 3 * width as usize * height as usize {
        return Err(Error::image(
            path,
            "EXR layer size disagrees with its header",
        ));
    }
    Ok((
        RgbImage {
            width,
            height,
            data,
        },
        info,
    ))
}

/// An error unless `image.data` holds exactly `3 * width * height` values.
fn check_buffer(path: &Path, image: &RgbImage) -> Result<()> {
    let expected = 3 * image.pixel_count();
    if image.data.len() != expected {
        return Err(Error::image(
            path,
            format!(
                "cannot write a {}x{} image from {} values (expected {expected})",
                image.width,
                image.height,
                image.data.len()
            ),
        ));
    }
    if image.width == 0 || image.height == 0 {
        return Err(Error::image(path, "cannot write an empty image"));
    }
    Ok(())
}

/// Interleaved samples for `channels` channels from linear RGB: grey is the mean of R, G and B (in linear
/// light, so a grey image read and written back is unchanged), alpha is `opaque`.
fn samples_from_rgb<T: Copy>(
    image: &RgbImage,
    channels: u8,
    encode: impl Fn(f32) -> T,
    opaque: T,
) -> Vec<T> {
    let channels = usize::from(channels);
    if channels == 3 {
        // RGB as stored: one pass of the values (an iterator of known length, no per-pixel pushes).
        return image.data.iter().map(|&v| encode(v)).collect();
    }
    let mut out = Vec::with_capacity(channels * image.pixel_count());
    for p in image.data.chunks_exact(3) {
        if channels >= 3 {
            out.extend([encode(p[0]), encode(p[1]), encode(p[2])]);
        } else {
            out.push(encode((p[0] + p[1] + p[2]) / 3.0));
        }
        if channels == 2 || channels == 4 {
            out.push(opaque);
        }
    }
    out
}

/// The integer image `info` describes, encoded from `image`.
fn dynamic_from_rgb(path: &Path, image: &RgbImage, info: &ImageInfo) -> Result<DynamicImage> {
    let (w, h) = (image.width, image.height);
    let bad_layout = || {
        Error::image(
            path,
            format!(
                "cannot write {:?} with {} channels of {} bits",
                info.format, info.channels, info.bit_depth
            ),
        )
    };
    let linear = info.encoding == Encoding::Linear;
    let srgb8 = srgb8_encoder();
    let enc8 = |v: f32| {
        if linear {
            unit_to_code(v, 255.0) as u8
        } else {
            srgb8.code(v)
        }
    };
    let enc16 = |v: f32| {
        if linear {
            unit_to_code(v, 65535.0) as u16
        } else {
            srgb16_from_linear(v)
        }
    };
    let built = match (info.bit_depth, info.channels) {
        (8, 1) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 1, enc8, 255))
            .map(DynamicImage::ImageLuma8),
        (8, 2) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 2, enc8, 255))
            .map(DynamicImage::ImageLumaA8),
        (8, 3) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 3, enc8, 255))
            .map(DynamicImage::ImageRgb8),
        (8, 4) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 4, enc8, 255))
            .map(DynamicImage::ImageRgba8),
        (16, 1) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 1, enc16, u16::MAX))
            .map(DynamicImage::ImageLuma16),
        (16, 2) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 2, enc16, u16::MAX))
            .map(DynamicImage::ImageLumaA16),
        (16, 3) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 3, enc16, u16::MAX))
            .map(DynamicImage::ImageRgb16),
        (16, 4) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 4, enc16, u16::MAX))
            .map(DynamicImage::ImageRgba16),
        // Float TIFF: `image` has no grey float layout, so grey is written as RGB.
        (32, 1..=3) => {
            ImageBuffer::from_raw(w, h, image.data.clone()).map(DynamicImage::ImageRgb32F)
        }
        (32, 4) => ImageBuffer::from_raw(w, h, samples_from_rgb(image, 4, |v| v, 1.0))
            .map(DynamicImage::ImageRgba32F),
        _ => return Err(bad_layout()),
    };
    built.ok_or_else(bad_layout)
}

/// Writes `image` in the format, bit depth and channel count of `info` (normally what [`read_image`] said).
///
/// Integer outputs are encoded with the sRGB curve (or scaled linearly for [`Encoding::Linear`]), clamped to
/// the code range and rounded to nearest; NaN becomes 0. Grey outputs take the mean of R, G and B; alpha, if
/// the file had one, is written fully opaque. JPEG is written at [`JPEG_QUALITY`] and always 8 bits (a 4-channel
/// request is written as RGB, JPEG has no alpha). EXR goes through [`write_exr`] (32-bit float), or half float
/// when `info.bit_depth` is 16. The file name's extension is not consulted.
pub fn write_image(path: impl AsRef<Path>, image: &RgbImage, info: &ImageInfo) -> Result<()> {
    let path = path.as_ref();
    check_buffer(path, image)?;
    if info.format == FileFormat::Exr {
        return write_exr_channels(path, image, info.bit_depth == 16, info.channels);
    }
    // A request no encoder takes fails before the file is made.
    encodable_info(path, info)?;
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = BufWriter::new(file);
    encode_image(path, image, info, None, &mut out)?;
    out.flush().map_err(|e| Error::io(path, e))
}

/// The layout the encoders write for `info` (JPEG: 8 bits, grey or RGB), or an error for what none can hold.
pub(crate) fn encodable_info(path: &Path, info: &ImageInfo) -> Result<ImageInfo> {
    match info.format {
        FileFormat::Exr => Err(Error::image(
            path,
            "EXR is written by write_exr, not encoded here",
        )),
        FileFormat::Png | FileFormat::Jpeg if info.bit_depth == 32 => Err(Error::image(
            path,
            format!("{:?} cannot hold 32-bit float samples", info.format),
        )),
        FileFormat::Jpeg => Ok(ImageInfo {
            bit_depth: 8,
            channels: if info.channels <= 2 { 1 } else { 3 },
            ..*info
        }),
        FileFormat::Png | FileFormat::Tiff => Ok(*info),
    }
}

/// Encodes `image` as [`write_image`] does (PNG, JPEG or TIFF; not EXR) into `out`; `path` names the file in
/// errors. `tiff_icc` is an ICC profile for a TIFF's `InterColorProfile` tag (the other formats' metadata is
/// spliced in afterwards by `crate::metadata`).
pub(crate) fn encode_image<W: Write + std::io::Seek>(
    path: &Path,
    image: &RgbImage,
    info: &ImageInfo,
    tiff_icc: Option<&[u8]>,
    out: &mut W,
) -> Result<()> {
    check_buffer(path, image)?;
    let info = encodable_info(path, info)?;
    let dynamic = dynamic_from_rgb(path, image, &info)?;
    let written = match info.format {
        FileFormat::Png => {
            use image::codecs::png::{CompressionType, FilterType, PngEncoder};
            // The average filter on every row, not the adaptive choice among the five (which filters each
            // row five times): on the 24-Mpixel views of BENCHMARKS.md the highlight-free image encodes in
            // 0.19 s instead of 0.24 s at the same 37.2 MB, the specular image in 0.05 s instead of 0.09 s
            // at 9.3 MB instead of 9.2. The pixels are the same either way.
            dynamic.write_with_encoder(PngEncoder::new_with_quality(
                &mut *out,
                CompressionType::Fast,
                FilterType::Avg,
            ))
        }
        FileFormat::Jpeg => dynamic.write_with_encoder(
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut *out, JPEG_QUALITY),
        ),
        FileFormat::Tiff => {
            use image::ImageEncoder;
            let mut encoder = image::codecs::tiff::TiffEncoder::new(&mut *out);
            if let Some(icc) = tiff_icc {
                encoder
                    .set_icc_profile(icc.to_vec())
                    .map_err(|e| Error::image(path, e.to_string()))?;
            }
            dynamic.write_with_encoder(encoder)
        }
        FileFormat::Exr => unreachable!("encodable_info refuses EXR"),
    };
    written.map_err(|e| image_error(path, e))
}

/// Writes `codes` (one byte a pixel, row-major, `width × height`) as an 8-bit grey PNG, with the encoder
/// settings of [`write_image`]. For maps whose values are already bytes (a confidence): no float image of three
/// channels is made on the way (at 6000 × 4000 that was 288 MB and a second of page faults a view).
pub fn write_grey8_png(
    path: impl AsRef<Path>,
    width: u32,
    height: u32,
    codes: &[u8],
) -> Result<()> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let path = path.as_ref();
    if codes.len() as u64 != u64::from(width) * u64::from(height) {
        return Err(Error::image(
            path,
            format!("{} bytes for a {width} × {height} grey image", codes.len()),
        ));
    }
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = BufWriter::new(file);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Avg)
        .write_image(codes, width, height, image::ExtendedColorType::L8)
        .map_err(|e| image_error(path, e))?;
    out.flush().map_err(|e| Error::io(path, e))
}

/// Writes `image` as a linear 32-bit float RGB OpenEXR file (run-length compression, lossless).
pub fn write_exr(path: impl AsRef<Path>, image: &RgbImage) -> Result<()> {
    let path = path.as_ref();
    check_buffer(path, image)?;
    write_exr_channels(path, image, false, 3)
}

/// Scan lines an EXR writer compresses side by side before writing them (about 18 MB of raw lines at 6000
/// pixels of 32-bit RGB: the whole file is never held twice).
const EXR_BATCH_LINES: usize = 256;

/// The EXR header `exr`'s own image writer makes for a `size` image of `names` channels (given sorted, as the
/// file lists them) of `sample` type: scan lines in increasing order, run-length compression, the display
/// window the data window.
fn exr_header(
    size: exr::math::Vec2<usize>,
    names: &[&str],
    sample: exr::meta::attribute::SampleType,
) -> exr::meta::header::Header {
    use exr::meta::attribute::{ChannelDescription, ChannelList, IntegerBounds, Text};
    use exr::meta::header::{ImageAttributes, LayerAttributes};
    use exr::meta::BlockDescription;

    let channels = names
        .iter()
        .map(|n| ChannelDescription::named(Text::new_or_panic(n), sample))
        .collect();
    let compression = exr::compression::Compression::RLE;
    let blocks = BlockDescription::ScanLines;
    exr::meta::header::Header {
        channels: ChannelList::new(channels),
        compression,
        blocks,
        chunk_count: exr::meta::compute_chunk_count(compression, size, blocks),
        line_order: exr::meta::attribute::LineOrder::Increasing,
        layer_size: size,
        shared_attributes: ImageAttributes::new(IntegerBounds::from_dimensions(size)),
        own_attributes: LayerAttributes::default(),
        deep: false,
        deep_data_version: None,
        max_samples_per_pixel: None,
    }
}

/// Writes an EXR with 1 (`Y`), 3 (`RGB`) or 4 (`RGBA`, alpha 1) channels, as `f32` or half float.
///
/// Run-length on scan lines: lossless like ZIP, 2-3 times faster to write, and the zeros around the mesh
/// (most of a full-resolution frame's specular and diffuse) compress as well; the files are about 10 %
/// larger than ZIP's. Scan lines, not tiles, so that every EXR reader (COLMAP's FreeImage among them)
/// takes the output images.
///
/// The lines go through `exr`'s block layer: each is laid out as the format stores it (every channel's
/// samples in turn, channels in name order, little endian) straight from the image, run-length compressed
/// by [`crate::exr_rle`] in parallel (rayon's pool, `--threads`) and written in order. The file is byte for
/// byte the one `exr`'s image writer makes (a test holds it to that), at a fraction of the time: that writer
/// calls a closure per pixel and compresses on one thread, a second a 24-Mpixel file.
fn write_exr_channels(path: &Path, image: &RgbImage, half: bool, channels: u8) -> Result<()> {
    use crate::exr_rle::{rle_block_from_raw, RleScratch};
    use exr::block::chunk::{Chunk, CompressedBlock, CompressedScanLineBlock};
    use exr::block::writer::ChunksWriter;
    use exr::math::Vec2;
    use exr::meta::attribute::SampleType;

    let (width, height) = (image.width as usize, image.height as usize);
    let size = Vec2(width, height);
    // Each file channel from the pixel's RGB, in the file's (name) order.
    let (names, sources): (&[&str], &[ExrSource]) = match channels {
        1 | 2 => (&["Y"], &[ExrSource::Mean]),
        4 => (
            &["A", "B", "G", "R"],
            &[
                ExrSource::One,
                ExrSource::Channel(2),
                ExrSource::Channel(1),
                ExrSource::Channel(0),
            ],
        ),
        _ => (
            &["B", "G", "R"],
            &[
                ExrSource::Channel(2),
                ExrSource::Channel(1),
                ExrSource::Channel(0),
            ],
        ),
    };
    let sample = if half {
        SampleType::F16
    } else {
        SampleType::F32
    };
    let header = exr_header(size, names, sample);
    let line_bytes = |y: usize, bytes: &mut Vec<u8>| {
        let row = &image.data[3 * y * width..3 * (y + 1) * width];
        bytes.clear();
        for source in sources {
            source.extend_le(row, half, bytes);
        }
    };
    let line_chunk = |y: usize, (bytes, scratch): &mut (Vec<u8>, RleScratch)| -> Result<Chunk> {
        line_bytes(y, bytes);
        let y_coordinate = i32::try_from(y)
            .map_err(|_| Error::image(path, format!("EXR: {height} lines are too many")))?;
        Ok(Chunk {
            layer_index: 0,
            compressed_block: CompressedBlock::ScanLine(CompressedScanLineBlock {
                y_coordinate,
                compressed_pixels_le: rle_block_from_raw(bytes, scratch),
            }),
        })
    };
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut failed = None;
    exr::block::write(
        BufWriter::new(file),
        std::iter::once(header).collect(),
        true,
        |_, writer| {
            for first in (0..height).step_by(EXR_BATCH_LINES) {
                let lines = first..(first + EXR_BATCH_LINES).min(height);
                let chunks: Vec<Result<Chunk>> = lines
                    .clone()
                    .into_par_iter()
                    .map_init(Default::default, |buffers, y| line_chunk(y, buffers))
                    .collect();
                for (y, chunk) in lines.zip(chunks) {
                    match chunk {
                        Ok(c) => writer.write_chunk(y, c)?,
                        Err(e) => {
                            failed = Some(e);
                            return Ok(());
                        }
                    }
                }
            }
            Ok(())
        },
    )
    .map_err(|e| error_from_exr(path, e))?;
    failed.map_or(Ok(()), Err)
}

/// What one channel of an EXR file holds, from the image's RGB.
#[derive(Debug, Clone, Copy)]
enum ExrSource {
    /// The mean of R, G and B (a grey file's `Y`).
    Mean,
    /// 1 (the alpha of an RGBA file).
    One,
    /// Channel `k` of RGB.
    Channel(usize),
}

impl ExrSource {
    /// Appends this channel of the RGB `row` to `bytes` as the file stores it: little-endian `f32`, or half.
    fn extend_le(self, row: &[f32], half: bool, bytes: &mut Vec<u8>) {
        let value = |p: &[f32]| match self {
            ExrSource::Mean => (p[0] + p[1] + p[2]) / 3.0,
            ExrSource::One => 1.0,
            ExrSource::Channel(k) => p[k],
        };
        let pixels = row.chunks_exact(3);
        if half {
            bytes.extend(pixels.flat_map(|p| exr::prelude::f16::from_f32(value(p)).to_le_bytes()));
        } else {
            bytes.extend(pixels.flat_map(|p| value(p).to_le_bytes()));
        }
    }
}

/// An error unless `image` is `width x height`, the size its camera in the sparse model declares.
pub fn check_size(path: impl AsRef<Path>, image: &RgbImage, width: u64, height: u64) -> Result<()> {
    check_dimensions(path, (image.width, image.height), width, height)
}

/// Checks that an image of `dims` (width, height) matches its camera's `width` × `height`.
pub fn check_dimensions(
    path: impl AsRef<Path>,
    dims: (u32, u32),
    width: u64,
    height: u64,
) -> Result<()> {
    if u64::from(dims.0) == width && u64::from(dims.1) == height {
        Ok(())
    } else {
        Err(Error::image(
            path,
            format!(
                "image is {}x{} but its camera says {width}x{height}",
                dims.0, dims.1
            ),
        ))
    }
}

/// Width and height of an image file, from its header only (no pixel is decoded).
pub fn image_dimensions(path: impl AsRef<Path>) -> Result<(u32, u32)> {
    let path = path.as_ref();
    let (file, is_exr) = open_and_sniff(path)?;
    if is_exr {
        drop(file);
        return dimensions_from_exr_size(path, exr_header_from_file(path)?.layer_size);
    }
    let reader = image_reader(path, file)?;
    file_format(path, reader.format())?;
    reader.into_dimensions().map_err(|e| image_error(path, e))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may unwrap (project rule); library code never does.
mod tests {
    use super::*;

    #[test]
    fn a_grey_png_holds_its_bytes_and_a_short_buffer_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let codes: Vec<u8> = (0..7 * 5).map(|i| (i * 37 % 256) as u8).collect();
        write_grey8_png(&path, 7, 5, &codes).unwrap();
        let back = image::open(&path).unwrap();
        assert_eq!(back.color(), image::ColorType::L8);
        assert_eq!(back.to_luma8().into_raw(), codes);
        let e = write_grey8_png(dir.path().join("short.png"), 7, 6, &codes).unwrap_err();
        assert!(e.to_string().contains("short.png"), "{e}");
        assert!(!dir.path().join("short.png").exists());
    }
    use crate::srgb::{linear_from_srgb8, srgb8_from_linear};
    use proptest::prelude::*;

    /// A test image whose values cover the range, with distinct channels.
    fn gradient(width: u32, height: u32) -> RgbImage {
        let mut img = RgbImage::new(width, height);
        for y in 0..height {
            for x in 0..width {
                let t = (x + y * width) as f32 / (width * height - 1).max(1) as f32;
                img.set(x, y, [t, 1.0 - t, (t * 7.0).fract()]);
            }
        }
        img
    }

    fn err_text<T: std::fmt::Debug>(result: Result<T>) -> String {
        match result {
            Ok(v) => panic!("expected an error, got {v:?}"),
            Err(e) => e.to_string(),
        }
    }

    fn info(format: FileFormat, bit_depth: u8, channels: u8) -> ImageInfo {
        ImageInfo {
            format,
            bit_depth,
            channels,
            encoding: Encoding::Srgb,
        }
    }

    #[test]
    fn get_set_layout() {
        let mut img = RgbImage::new(3, 2);
        img.set(2, 1, [1.0, 2.0, 3.0]);
        assert_eq!(img.get(2, 1), [1.0, 2.0, 3.0]);
        assert_eq!(&img.data[15..18], &[1.0, 2.0, 3.0]);
        assert_eq!(img.data.len(), 18);
    }

    #[test]
    fn png8_is_exact_in_8_bit_space() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        // Every 8-bit code in every channel.
        let codes: Vec<u8> = (0..=255u8).collect();
        let raw: Vec<u8> = codes.iter().flat_map(|&c| [c, 255 - c, c / 2]).collect();
        image::RgbImage::from_raw(16, 16, raw.clone())
            .unwrap()
            .save(&path)
            .unwrap();
        let (img, got) = read_image(&path, Encoding::Srgb).unwrap();
        assert_eq!(got, info(FileFormat::Png, 8, 3));
        assert_eq!((img.width, img.height), (16, 16));
        assert_eq!(
            img.get(1, 0),
            [
                linear_from_srgb8(1),
                linear_from_srgb8(254),
                linear_from_srgb8(0)
            ]
        );
        let out = dir.path().join("b.png");
        write_image(&out, &img, &got).unwrap();
        let back = image::open(&out).unwrap().into_rgb8().into_raw();
        assert_eq!(back, raw);
        assert_eq!(image_dimensions(&out).unwrap(), (16, 16));
    }

    #[test]
    fn stored_images_keep_the_codes_and_decode_as_read_image_does() {
        let dir = tempfile::tempdir().unwrap();
        let img = gradient(23, 9);
        let cases = [
            (info(FileFormat::Png, 8, 3), 3),
            (info(FileFormat::Png, 8, 1), 3),
            (info(FileFormat::Png, 16, 4), 6),
            (info(FileFormat::Tiff, 32, 3), 12),
            (info(FileFormat::Exr, 16, 3), 12),
        ];
        for (i, (kind, bytes_per_pixel)) in cases.into_iter().enumerate() {
            for encoding in [Encoding::Srgb, Encoding::Linear] {
                let ext = match kind.format {
                    FileFormat::Png => "png",
                    FileFormat::Tiff => "tif",
                    _ => "exr",
                };
                let path = dir.path().join(format!("s{i}.{ext}"));
                write_image(&path, &img, &ImageInfo { encoding, ..kind }).unwrap();
                let (linear, info_a) = read_image(&path, encoding).unwrap();
                let (stored, info_b) = read_image_stored(&path, encoding).unwrap();
                // The header alone says what the decode does.
                let (w, h, info_c) = read_image_header(&path, encoding).unwrap();
                assert_eq!(
                    (w, h, info_c),
                    (stored.width, stored.height, info_b),
                    "{path:?}"
                );
                assert_eq!(info_a, info_b);
                assert_eq!((stored.width, stored.height), (23, 9));
                assert_eq!(
                    stored.sample_bytes(),
                    bytes_per_pixel * stored.pixel_count()
                );
                assert_eq!(stored.linear(), linear);
                for p in [0, 5, 23 * 9 - 1] {
                    let (x, y) = ((p % 23) as u32, (p / 23) as u32);
                    assert_eq!(
                        stored.rgb(p),
                        linear.get(x, y),
                        "{kind:?} {encoding:?} pixel {p}"
                    );
                }
            }
        }
    }

    #[test]
    fn png16_round_trip_and_linear_encoding() {
        let dir = tempfile::tempdir().unwrap();
        let img = gradient(37, 11);
        for encoding in [Encoding::Srgb, Encoding::Linear] {
            let path = dir.path().join("c.png");
            let i = ImageInfo {
                encoding,
                ..info(FileFormat::Png, 16, 3)
            };
            write_image(&path, &img, &i).unwrap();
            let (back, got) = read_image(&path, encoding).unwrap();
            assert_eq!(got, i);
            for (a, b) in img.data.iter().zip(&back.data) {
                assert!((a - b).abs() < 1e-4, "{a} vs {b}");
            }
            // Re-encoding what was read reproduces the same 16-bit codes.
            let raw = image::open(&path).unwrap().into_rgb16().into_raw();
            write_image(&path, &back, &got).unwrap();
            assert_eq!(image::open(&path).unwrap().into_rgb16().into_raw(), raw);
        }
        // Linear: a code is just the value scaled.
        let path = dir.path().join("lin.png");
        image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(1, 1, vec![0u16, 32768, 65535])
            .unwrap()
            .save(&path)
            .unwrap();
        let (lin, _) = read_image(&path, Encoding::Linear).unwrap();
        assert_eq!(lin.get(0, 0), [0.0, 32768.0 / 65535.0, 1.0]);
    }

    #[test]
    fn jpeg_is_close() {
        let dir = tempfile::tempdir().unwrap();
        let mut img = RgbImage::new(32, 24);
        for y in 0..24 {
            for x in 0..32 {
                let v = x as f32 / 31.0;
                img.set(x, y, [v, v * 0.5, 0.2]);
            }
        }
        let path = dir.path().join("a.jpg");
        write_image(&path, &img, &info(FileFormat::Jpeg, 8, 3)).unwrap();
        let (back, got) = read_image(&path, Encoding::Srgb).unwrap();
        assert_eq!(got, info(FileFormat::Jpeg, 8, 3));
        assert_eq!(
            read_image_header(&path, Encoding::Srgb).unwrap(),
            (32, 24, got)
        );
        let rmse = (img
            .data
            .iter()
            .zip(&back.data)
            .map(|(a, b)| {
                let d = crate::srgb::srgb_from_linear(*a) - crate::srgb::srgb_from_linear(*b);
                d * d
            })
            .sum::<f32>()
            / img.data.len() as f32)
            .sqrt();
        assert!(rmse < 0.02, "rmse {rmse}");
    }

    #[test]
    fn tiff_8_16_32_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let img = gradient(20, 9);
        let path = dir.path().join("a.tif");
        for (depth, tolerance) in [(8u8, 0.0f32), (16, 0.0), (32, 0.0)] {
            for channels in [1u8, 3, 4] {
                let i = info(FileFormat::Tiff, depth, channels);
                write_image(&path, &img, &i).unwrap();
                let (once, got) = read_image(&path, Encoding::Srgb).unwrap();
                let expected_channels = if depth == 32 && channels == 1 {
                    3
                } else {
                    channels
                };
                assert_eq!(got.bit_depth, depth);
                assert_eq!(got.channels, expected_channels);
                assert_eq!(got.format, FileFormat::Tiff);
                if depth == 32 {
                    assert_eq!(got.encoding, Encoding::Linear);
                    if channels != 1 {
                        assert_eq!(once.data, img.data);
                    }
                }
                // What was read, written and read again is identical (exact in the file's code space).
                write_image(&path, &once, &got).unwrap();
                let (twice, _) = read_image(&path, Encoding::Srgb).unwrap();
                for (a, b) in once.data.iter().zip(&twice.data) {
                    assert!((a - b).abs() <= tolerance, "depth {depth}: {a} vs {b}");
                }
            }
        }
    }

    /// The file `exr`'s own image writer makes of `image` (the reference the block-level writer is held to).
    fn exr_by_the_image_writer(path: &Path, image: &RgbImage, half: bool, channels: u8) {
        use exr::prelude::{
            f16, Encoding as ExrEncoding, Image, SpecificChannels, Vec2, WritableImage,
        };
        let size = (image.width as usize, image.height as usize);
        let width = image.width as usize;
        let px = move |Vec2(x, y): Vec2<usize>| {
            let i = 3 * (y * width + x);
            [image.data[i], image.data[i + 1], image.data[i + 2]]
        };
        let encoding = ExrEncoding {
            compression: exr::prelude::Compression::RLE,
            blocks: exr::prelude::Blocks::ScanLines,
            line_order: exr::prelude::LineOrder::Increasing,
        };
        let h = |v: f32| f16::from_f32(v);
        match (channels, half) {
            (1, false) => Image::from_encoded_channels(
                size,
                encoding,
                SpecificChannels::build()
                    .with_channel("Y")
                    .with_pixel_fn(|p| {
                        let [r, g, b] = px(p);
                        ((r + g + b) / 3.0,)
                    }),
            )
            .write()
            .to_file(path),
            (1, true) => Image::from_encoded_channels(
                size,
                encoding,
                SpecificChannels::build()
                    .with_channel("Y")
                    .with_pixel_fn(|p| {
                        let [r, g, b] = px(p);
                        (h((r + g + b) / 3.0),)
                    }),
            )
            .write()
            .to_file(path),
            (4, false) => Image::from_encoded_channels(
                size,
                encoding,
                SpecificChannels::rgba(|p| {
                    let [r, g, b] = px(p);
                    (r, g, b, 1.0f32)
                }),
            )
            .write()
            .to_file(path),
            (4, true) => Image::from_encoded_channels(
                size,
                encoding,
                SpecificChannels::rgba(|p| {
                    let [r, g, b] = px(p);
                    (h(r), h(g), h(b), f16::ONE)
                }),
            )
            .write()
            .to_file(path),
            (_, false) => Image::from_encoded_channels(
                size,
                encoding,
                SpecificChannels::rgb(|p| {
                    let [r, g, b] = px(p);
                    (r, g, b)
                }),
            )
            .write()
            .to_file(path),
            (_, true) => Image::from_encoded_channels(
                size,
                encoding,
                SpecificChannels::rgb(|p| {
                    let [r, g, b] = px(p);
                    (h(r), h(g), h(b))
                }),
            )
            .write()
            .to_file(path),
        }
        .unwrap();
    }

    #[test]
    fn exr_files_are_byte_for_byte_those_of_the_image_writer() {
        let dir = tempfile::tempdir().unwrap();
        // Taller than one batch of lines, with runs of zeros (which RLE packs) and of noise (which it
        // leaves raw), negatives and values beyond half's range.
        let (w, h) = (29u32, EXR_BATCH_LINES as u32 + 37);
        let mut img = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let k = (x * 7919 + y * 104729) % 1009;
                let v = if x < 9 { 0.0 } else { k as f32 / 1009.0 };
                img.set(x, y, [v, 0.5 * v - 0.1, if k == 3 { 1e6 } else { v * v }]);
            }
        }
        // Wide lines whose runs pass a token's longest (128 bytes): flat spans, a ramp, and noise.
        let mut wide = RgbImage::new(300, 7);
        for y in 0..7u32 {
            for x in 0..300u32 {
                let k = (x * 7919 + y * 104729) % 1009;
                let v = match (y, x) {
                    (0, _) => 0.0,
                    (1, _) => 0.25,
                    (2, _) => x as f32 / 300.0,
                    (_, x) if x < 150 => 0.0,
                    _ => k as f32 / 1009.0,
                };
                wide.set(x, y, [v, v, if y == 6 { 1.0 } else { v }]);
            }
        }
        for image in [&img, &wide] {
            for (half, channels) in [
                (false, 3u8),
                (true, 3),
                (false, 4),
                (true, 4),
                (false, 1),
                (true, 1),
            ] {
                let (ours, theirs) = (dir.path().join("ours.exr"), dir.path().join("theirs.exr"));
                write_exr_channels(&ours, image, half, channels).unwrap();
                exr_by_the_image_writer(&theirs, image, half, channels);
                assert!(
                    std::fs::read(&ours).unwrap() == std::fs::read(&theirs).unwrap(),
                    "{}×{}: {channels} channels, half {half}",
                    image.width,
                    image.height
                );
            }
        }
    }

    #[test]
    fn exr_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let mut img = gradient(13, 7);
        img.set(0, 0, [12.5, -0.25, 1e-7]);
        let path = dir.path().join("a.exr");
        write_exr(&path, &img).unwrap();
        let (back, got) = read_image(&path, Encoding::Srgb).unwrap();
        assert_eq!(back, img);
        assert_eq!(
            got,
            ImageInfo {
                encoding: Encoding::Linear,
                ..info(FileFormat::Exr, 32, 3)
            }
        );
        assert_eq!(image_dimensions(&path).unwrap(), (13, 7));

        // Half float and grey keep their layout; values within half precision.
        for (depth, channels) in [(16u8, 3u8), (16, 4), (32, 1), (16, 1)] {
            let i = ImageInfo {
                encoding: Encoding::Linear,
                ..info(FileFormat::Exr, depth, channels)
            };
            write_image(&path, &back, &i).unwrap();
            let (again, got) = read_image(&path, Encoding::Srgb).unwrap();
            assert_eq!(got, i);
            for (p, q) in back.data.chunks(3).zip(again.data.chunks(3)) {
                let expected = if channels == 1 {
                    [(p[0] + p[1] + p[2]) / 3.0; 3]
                } else {
                    [p[0], p[1], p[2]]
                };
                for k in 0..3 {
                    assert!(
                        (expected[k] - q[k]).abs() <= 1e-3 * expected[k].abs().max(1e-2),
                        "{expected:?} {q:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn grey_becomes_rgb_and_is_written_as_grey() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("g.png");
        let raw: Vec<u8> = (0..64).map(|i| (i * 4) as u8).collect();
        image::GrayImage::from_raw(8, 8, raw.clone())
            .unwrap()
            .save(&path)
            .unwrap();
        let (img, got) = read_image(&path, Encoding::Srgb).unwrap();
        assert_eq!(got, info(FileFormat::Png, 8, 1));
        let [r, g, b] = img.get(3, 0);
        assert_eq!((r, g), (b, b));
        assert_eq!(r, linear_from_srgb8(12));
        write_image(&path, &img, &got).unwrap();
        assert!(matches!(
            image::open(&path).unwrap(),
            DynamicImage::ImageLuma8(_)
        ));
        assert_eq!(image::open(&path).unwrap().into_luma8().into_raw(), raw);

        // Grey + alpha: alpha dropped on read, written back opaque.
        let la: Vec<u8> = (0..16).flat_map(|i| [i as u8 * 10, 7]).collect();
        image::ImageBuffer::<image::LumaA<u8>, _>::from_raw(4, 4, la)
            .unwrap()
            .save(&path)
            .unwrap();
        let (img, got) = read_image(&path, Encoding::Srgb).unwrap();
        assert_eq!(got.channels, 2);
        write_image(&path, &img, &got).unwrap();
        let back = image::open(&path).unwrap().into_luma_alpha8().into_raw();
        assert!(back
            .chunks(2)
            .enumerate()
            .all(|(i, p)| p == [i as u8 * 10, 255]));
    }

    #[test]
    fn rgba_alpha_is_dropped_and_written_opaque() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        image::RgbaImage::from_raw(1, 2, vec![10, 20, 30, 0, 40, 50, 60, 128])
            .unwrap()
            .save(&path)
            .unwrap();
        let (img, got) = read_image(&path, Encoding::Srgb).unwrap();
        assert_eq!(got.channels, 4);
        assert_eq!(
            img.get(0, 1),
            [
                linear_from_srgb8(40),
                linear_from_srgb8(50),
                linear_from_srgb8(60)
            ]
        );
        write_image(&path, &img, &got).unwrap();
        assert_eq!(
            image::open(&path).unwrap().into_rgba8().into_raw(),
            vec![10, 20, 30, 255, 40, 50, 60, 255]
        );
    }

    #[test]
    fn integer_outputs_clamp_and_round() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let img = RgbImage {
            width: 2,
            height: 1,
            data: vec![-1.0, 5.0, f32::NAN, 0.5, 0.0, 1.0],
        };
        write_image(&path, &img, &info(FileFormat::Png, 8, 3)).unwrap();
        let raw = image::open(&path).unwrap().into_rgb8().into_raw();
        assert_eq!(raw, vec![0, 255, 0, srgb8_from_linear(0.5), 0, 255]);
        assert_eq!(srgb8_from_linear(0.5), 188);
    }

    #[test]
    fn corrupt_and_missing_files_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("full.png");
        write_image(&path, &gradient(64, 64), &info(FileFormat::Png, 8, 3)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        for (name, cut) in [
            ("trunc.png", bytes.len() / 2),
            ("header.png", 20),
            ("magic.png", 4),
        ] {
            let p = dir.path().join(name);
            std::fs::write(&p, &bytes[..cut]).unwrap();
            let msg = err_text(read_image(&p, Encoding::Srgb));
            assert!(msg.contains(name), "{msg}");
        }
        let p = dir.path().join("empty.exr");
        std::fs::write(&p, EXR_MAGIC).unwrap();
        assert!(err_text(read_image(&p, Encoding::Srgb)).contains("empty.exr"));
        let p = dir.path().join("text.png");
        std::fs::write(&p, b"hello, not an image").unwrap();
        let msg = err_text(read_image(&p, Encoding::Srgb));
        assert!(
            msg.contains("text.png") && msg.contains("not a PNG"),
            "{msg}"
        );

        let missing = dir.path().join("missing.jpg");
        let err = read_image(&missing, Encoding::Srgb).unwrap_err();
        assert!(matches!(err, Error::Io { .. }));
        assert!(err.to_string().contains("missing.jpg"));
        assert!(matches!(
            image_dimensions(&missing).unwrap_err(),
            Error::Io { .. }
        ));
    }

    #[test]
    fn size_mismatch_message() {
        let img = RgbImage::new(640, 480);
        assert!(check_size("x.png", &img, 640, 480).is_ok());
        let msg = err_text(check_size("images/x.png", &img, 600, 800));
        assert!(msg.contains("images/x.png"), "{msg}");
        assert!(
            msg.contains("image is 640x480 but its camera says 600x800"),
            "{msg}"
        );
    }

    #[test]
    fn bad_write_requests_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.png");
        let mut img = RgbImage::new(2, 2);
        assert!(
            err_text(write_image(&path, &img, &info(FileFormat::Png, 32, 3))).contains("w.png")
        );
        assert!(
            err_text(write_image(&path, &img, &info(FileFormat::Png, 12, 3))).contains("12 bits")
        );
        img.data.pop();
        assert!(
            err_text(write_image(&path, &img, &info(FileFormat::Png, 8, 3))).contains("11 values")
        );
        assert!(err_text(write_exr(&path, &img)).contains("11 values"));
    }

    #[test]
    fn extension_names_format() {
        assert_eq!(
            FileFormat::from_extension("a/b.JPG"),
            Some(FileFormat::Jpeg)
        );
        assert_eq!(FileFormat::from_extension("b.tiff"), Some(FileFormat::Tiff));
        assert_eq!(FileFormat::from_extension("b.exr"), Some(FileFormat::Exr));
        assert_eq!(FileFormat::from_extension("b.bmp"), None);
        assert_eq!(FileFormat::from_extension("noext"), None);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Any 8-bit RGB PNG read and written back gives the same codes.
        #[test]
        fn png8_codes_survive((w, h, raw) in (1u32..9, 1u32..9).prop_flat_map(|(w, h)| {
            (Just(w), Just(h), prop::collection::vec(any::<u8>(), (3 * w * h) as usize))
        })) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("p.png");
            image::RgbImage::from_raw(w, h, raw.clone()).unwrap().save(&path).unwrap();
            let (img, got) = read_image(&path, Encoding::Srgb).unwrap();
            write_image(&path, &img, &got).unwrap();
            prop_assert_eq!(image::open(&path).unwrap().into_rgb8().into_raw(), raw);
        }
    }
}
