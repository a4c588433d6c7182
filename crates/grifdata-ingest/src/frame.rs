//! One camera frame from source bytes to the stored image: decode (JPEG by [`jpeg`], DCT-scaled
//! toward the output size; PNG with `image`; raw ROS encodings by hand), resize with
//! `fast_image_resize` (SIMD Lanczos3), encode.
//! This is the hot path of ingest; `benches/ingest.rs` measures it as the "ceiling".

use fast_image_resize as fir;
use grifdata_format::{EncodedImage, ImageCodec};

pub use crate::jpeg::Rgb;
use crate::jpeg::{self, JpegError};

/// Why a frame could not become a stored image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// A JPEG that does not decode completely (see [`jpeg`]: cut short or corrupt).
    #[error("{0}")]
    Jpeg(JpegError),
    /// A PNG that does not decode completely: cut short, a bad checksum, bad compressed data.
    #[error("corrupt PNG ({len} bytes): {detail}")]
    Png {
        /// Bytes of the PNG.
        len: usize,
        /// The decoder's words.
        detail: String,
    },
    /// Encoded bytes of no image format ingest reads.
    #[error("{len} bytes that are neither JPEG nor PNG (starts {})", hex(head))]
    NotAnImage {
        /// Bytes held.
        len: usize,
        /// The first (up to 4) of them.
        head: Vec<u8>,
    },
    /// A raw image in an encoding ingest does not convert.
    #[error("unknown image encoding {0:?}; supported: {supported}", supported = RAW_ENCODINGS.join(", "))]
    UnknownEncoding(String),
    /// A raw image whose row step is shorter than a row of its pixels.
    #[error("a {width}-pixel {encoding} row needs {row} bytes but the message's step is {step}")]
    RawStep {
        /// Columns.
        width: u32,
        /// ROS encoding.
        encoding: String,
        /// Bytes per row declared.
        step: u32,
        /// Bytes a row of pixels takes.
        row: u64,
    },
    /// A raw image message that carries fewer bytes than the frame it declares.
    #[error(
        "claims a {width}x{height} {encoding} image (step {step}, {needed} bytes) but carries {got} bytes"
    )]
    RawSize {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// ROS encoding.
        encoding: String,
        /// Bytes per row.
        step: u32,
        /// Bytes the declared frame takes.
        needed: u64,
        /// Bytes carried.
        got: usize,
    },
    /// The resize to the output size failed.
    #[error("resizing a {width}x{height} frame failed: {detail}")]
    Resize {
        /// Columns of the decoded frame.
        width: u32,
        /// Rows of the decoded frame.
        height: u32,
        /// `fast_image_resize`'s words.
        detail: String,
    },
    /// The stored frame could not be encoded.
    #[error("encoding the stored frame failed: {0}")]
    Encode(JpegError),
}

fn hex(bytes: &[u8]) -> String {
    let head: Vec<String> = bytes.iter().map(|b| format!("{b:02x}")).collect();
    head.join(" ")
}

/// A frame as the source holds it.
#[derive(Debug, Clone)]
pub enum FrameInput {
    /// A JPEG or PNG file (`CompressedImage`, Bridge `im_t.jpg`).
    Encoded(Vec<u8>),
    /// A `sensor_msgs/Image`.
    Raw {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// ROS encoding string (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`, `mono16`, ...).
        encoding: String,
        /// Bytes per row.
        step: u32,
        /// Byte order of 16-bit pixels.
        is_bigendian: bool,
        /// Pixels.
        data: Vec<u8>,
    },
}

impl FrameInput {
    /// Bytes held.
    #[must_use]
    pub fn len(&self) -> usize {
        match self {
            Self::Encoded(b) => b.len(),
            Self::Raw { data, .. } => data.len(),
        }
    }

    /// True when no bytes are held.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// How frames are fitted to the output size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Fit {
    /// Scale each axis independently (BridgeData's squash; aspect not kept).
    #[default]
    Squash,
    /// Crop the largest centered region of the output aspect, then scale.
    CenterCrop,
}

/// Which JPEG codecs decode the sources' frames and encode the stored ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum JpegPath {
    /// The fastest this build and process have: libjpeg-turbo when the build links it
    /// (unless `GRIFDATA_JPEG_DECODER=rust`), else pure Rust. The two give frames about a
    /// grey level apart, so the stored bytes depend on the build.
    #[default]
    Fastest,
    /// Pure Rust (zune-jpeg, jpeg-encoder) on every build: the same stored bytes whatever
    /// the build found, for results that must not depend on it (the demo's table).
    Portable,
}

impl JpegPath {
    /// The decoder (and encoder) this path uses in this process.
    #[must_use]
    pub fn decoder(self) -> jpeg::Decoder {
        match self {
            Self::Fastest => jpeg::Decoder::active(),
            Self::Portable => jpeg::Decoder::Rust,
        }
    }
}

/// Output size, fit and codec of stored frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageOptions {
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
    /// Squash or center crop.
    pub fit: Fit,
    /// Stored encoding.
    pub codec: ImageCodec,
    /// The JPEG codecs of the decode and the encode.
    pub jpeg: JpegPath,
}

impl Default for ImageOptions {
    fn default() -> Self {
        Self {
            width: 128,
            height: 128,
            fit: Fit::Squash,
            codec: ImageCodec::Jpeg { quality: 90 },
            jpeg: JpegPath::Fastest,
        }
    }
}

/// Decodes a frame to RGB8 at its full size.
pub fn decode(input: &FrameInput) -> Result<Rgb, FrameError> {
    decode_with(input, None, jpeg::Decoder::active())
}

/// Decodes a frame to RGB8 with a chosen JPEG decoder; a JPEG is decoded DCT-reduced when
/// the result still covers `target` (see [`jpeg::draft_denominator`]), so the output may be
/// larger than `target`.
pub fn decode_with(
    input: &FrameInput,
    target: Option<(u32, u32)>,
    decoder: jpeg::Decoder,
) -> Result<Rgb, FrameError> {
    match input {
        FrameInput::Encoded(bytes) => decode_encoded(bytes, target, decoder),
        FrameInput::Raw {
            width,
            height,
            encoding,
            step,
            is_bigendian,
            data,
        } => raw_to_rgb(*width, *height, encoding, *step, *is_bigendian, data),
    }
}

fn decode_encoded(
    bytes: &[u8],
    target: Option<(u32, u32)>,
    decoder: jpeg::Decoder,
) -> Result<Rgb, FrameError> {
    if bytes.starts_with(&[0xFF, 0xD8]) {
        return jpeg::decode(bytes, target, decoder).map_err(FrameError::Jpeg);
    }
    if bytes.starts_with(b"\x89PNG") {
        let image = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
            .map_err(|e| FrameError::Png {
                len: bytes.len(),
                detail: e.to_string(),
            })?
            .into_rgb8();
        return Ok(Rgb {
            width: image.width(),
            height: image.height(),
            pixels: image.into_raw(),
        });
    }
    Err(FrameError::NotAnImage {
        len: bytes.len(),
        head: bytes.iter().take(4).copied().collect(),
    })
}

/// Raw ROS encodings ingest understands.
pub const RAW_ENCODINGS: &[&str] = &[
    "rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16", "8UC1", "8UC3", "8UC4",
];

/// Bytes a pixel of a raw ROS encoding takes, `None` for one ingest does not convert.
fn raw_bytes_per_pixel(encoding: &str) -> Option<u32> {
    match encoding {
        "rgb8" | "bgr8" | "8UC3" => Some(3),
        "rgba8" | "bgra8" | "8UC4" => Some(4),
        "mono8" | "8UC1" => Some(1),
        "mono16" | "16UC1" => Some(2),
        _ => None,
    }
}

/// Why a raw image message (`sensor_msgs/Image` of `width` x `height` pixels in `encoding`,
/// `step` bytes a row, `len` bytes of data) cannot hold the frame it declares, if it cannot:
/// an unknown encoding, fewer than `step * height` bytes (a row at least), a step shorter
/// than a row.
#[must_use]
pub fn raw_image_problem(
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    len: usize,
) -> Option<FrameError> {
    let Some(bytes_per_pixel) = raw_bytes_per_pixel(encoding) else {
        return Some(FrameError::UnknownEncoding(encoding.to_owned()));
    };
    let row = u64::from(width) * u64::from(bytes_per_pixel);
    let needed = u64::from(step).max(row) * u64::from(height);
    if width == 0 || height == 0 || (len as u64) < needed {
        return Some(FrameError::RawSize {
            width,
            height,
            encoding: encoding.to_owned(),
            step,
            needed,
            got: len,
        });
    }
    (u64::from(step) < row).then(|| FrameError::RawStep {
        width,
        encoding: encoding.to_owned(),
        step,
        row,
    })
}

fn raw_to_rgb(
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    is_bigendian: bool,
    data: &[u8],
) -> Result<Rgb, FrameError> {
    if let Some(problem) = raw_image_problem(width, height, encoding, step, data.len()) {
        return Err(problem);
    }
    // Known to be an encoding ingest converts: checked above.
    let channels = raw_bytes_per_pixel(encoding).map_or(3, |b| b as usize);
    let (w, h) = (width as usize, height as usize);
    let row = w * channels;
    let step = step as usize;
    let mut pixels = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        let line = &data[y * step..y * step + row];
        match encoding {
            "rgb8" => pixels.extend_from_slice(line),
            "bgr8" | "8UC3" => {
                for p in line.chunks_exact(3) {
                    pixels.extend_from_slice(&[p[2], p[1], p[0]]);
                }
            }
            "rgba8" => {
                for p in line.chunks_exact(4) {
                    pixels.extend_from_slice(&p[..3]);
                }
            }
            "bgra8" | "8UC4" => {
                for p in line.chunks_exact(4) {
                    pixels.extend_from_slice(&[p[2], p[1], p[0]]);
                }
            }
            "mono8" | "8UC1" => {
                for &v in line {
                    pixels.extend_from_slice(&[v, v, v]);
                }
            }
            _ => {
                // 16-bit: keep the high byte.
                for p in line.chunks_exact(2) {
                    let v = if is_bigendian { p[0] } else { p[1] };
                    pixels.extend_from_slice(&[v, v, v]);
                }
            }
        }
    }
    Ok(Rgb {
        width,
        height,
        pixels,
    })
}

/// Resizes to the output size (Lanczos3, with antialiasing when downscaling).
pub fn resize(rgb: Rgb, options: &ImageOptions) -> Result<Rgb, FrameError> {
    if rgb.width == options.width && rgb.height == options.height {
        return Ok(rgb);
    }
    resize_from(rgb.width, rgb.height, &rgb.pixels, options)
}

/// Resizes `pixels` (`width * height` RGB8) to the output size, with this thread's
/// [`fir::Resizer`] (its scratch buffers are kept from frame to frame).
pub fn resize_from(
    width: u32,
    height: u32,
    pixels: &[u8],
    options: &ImageOptions,
) -> Result<Rgb, FrameError> {
    thread_local! {
        static RESIZER: std::cell::RefCell<fir::Resizer> =
            std::cell::RefCell::new(fir::Resizer::new());
    }
    let failed = |detail: String| FrameError::Resize {
        width,
        height,
        detail,
    };
    let source = fir::images::ImageRef::new(width, height, pixels, fir::PixelType::U8x3)
        .map_err(|e| failed(format!("bad pixel buffer: {e}")))?;
    let mut target = fir::images::Image::new(options.width, options.height, fir::PixelType::U8x3);
    let mut resize_options =
        fir::ResizeOptions::new().resize_alg(fir::ResizeAlg::Convolution(lanczos3()));
    if options.fit == Fit::CenterCrop {
        resize_options = resize_options.fit_into_destination(Some((0.5, 0.5)));
    }
    RESIZER
        .with_borrow_mut(|resizer| resizer.resize(&source, &mut target, &resize_options))
        .map_err(|e| failed(e.to_string()))?;
    Ok(Rgb {
        width: options.width,
        height: options.height,
        pixels: target.into_vec(),
    })
}

/// Lanczos3 (`sinc(x) sinc(x / 3)` on `|x| < 3`), read from a table.
///
/// `fast_image_resize` recomputes a resize's coefficients on every call, and with its
/// built-in Lanczos3 that is two `sin` calls a tap: about 0.12 ms of a 320x240 -> 128x128
/// frame's 0.27 ms in the profile. The table holds the exact function every 1/4096 and is
/// read with linear interpolation. The error is below 1e-7, three orders under the 14-bit
/// fixed-point steps the u8 convolution rounds the coefficients to.
fn lanczos3() -> fir::FilterType {
    let filter = fir::Filter::new("Lanczos3 (tabulated)", lanczos3_tabulated, LANCZOS_SUPPORT)
        .unwrap_or_else(|_| unreachable!("a finite, positive support"));
    fir::FilterType::Custom(filter)
}

const LANCZOS_STEPS: usize = 4096;
const LANCZOS_SUPPORT: f64 = 3.0;

/// [`lanczos3_exact`] by linear interpolation in a table of its values every
/// `1 / LANCZOS_STEPS`.
fn lanczos3_tabulated(x: f64) -> f64 {
    static TABLE: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    let x = x.abs();
    if x >= LANCZOS_SUPPORT {
        return 0.0;
    }
    let table = TABLE.get_or_init(|| {
        (0..=LANCZOS_STEPS * 3 + 1)
            .map(|i| lanczos3_exact(i as f64 / LANCZOS_STEPS as f64))
            .collect()
    });
    let at = x * LANCZOS_STEPS as f64;
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "0 <= at < 3 * LANCZOS_STEPS"
    )]
    let i = at as usize;
    let frac = at - i as f64;
    table[i] + (table[i + 1] - table[i]) * frac
}

/// `sinc(x) sinc(x / 3)` for `|x| < 3`, else 0: the function [`lanczos3`] tabulates.
fn lanczos3_exact(x: f64) -> f64 {
    if x.abs() >= 3.0 {
        return 0.0;
    }
    if x == 0.0 {
        return 1.0;
    }
    let a = std::f64::consts::PI * x;
    let b = a / 3.0;
    (a.sin() / a) * (b.sin() / b)
}

/// Decode, resize and encode one frame, with the JPEG codecs of `options.jpeg`.
///
/// # Errors
/// A frame that does not decode completely, or cannot be resized or encoded.
pub fn process(input: &FrameInput, options: &ImageOptions) -> Result<EncodedImage, FrameError> {
    process_with(input, options, options.jpeg.decoder())
}

/// The decoded and resized pixels of one frame, before encoding.
pub fn pixels(
    input: &FrameInput,
    options: &ImageOptions,
    decoder: jpeg::Decoder,
) -> Result<Rgb, FrameError> {
    let target = Some((options.width, options.height));
    if let FrameInput::Encoded(bytes) = input
        && bytes.starts_with(&[0xFF, 0xD8])
    {
        // The decoded frame is only an input to the resize: decode it into this thread's
        // buffer, reused frame after frame (no allocation, no zeroing, no page faults).
        thread_local! {
            static DECODED: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        return DECODED.with_borrow_mut(|buffer| {
            let (width, height) =
                jpeg::decode_into(bytes, target, decoder, buffer).map_err(FrameError::Jpeg)?;
            if (width, height) == (options.width, options.height) {
                return Ok(Rgb {
                    width,
                    height,
                    pixels: buffer.clone(),
                });
            }
            resize_from(width, height, buffer, options)
        });
    }
    resize(decode_with(input, target, decoder)?, options)
}

/// [`process`] with a chosen JPEG decoder.
pub fn process_with(
    input: &FrameInput,
    options: &ImageOptions,
    decoder: jpeg::Decoder,
) -> Result<EncodedImage, FrameError> {
    jpeg::encode(&pixels(input, options, decoder)?, options.codec, decoder)
        .map_err(FrameError::Encode)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tabulated_lanczos_matches_the_function() {
        let fir::FilterType::Custom(filter) = lanczos3() else {
            unreachable!()
        };
        assert!((filter.support() - 3.0).abs() < f64::EPSILON);
        let mut worst = 0.0_f64;
        for i in -40_000..=40_000 {
            let x = f64::from(i) * 3.1 / 40_000.0;
            worst = worst.max((lanczos3_tabulated(x) - lanczos3_exact(x)).abs());
        }
        assert!(worst < 1e-7, "largest error {worst}");
        assert!((lanczos3_exact(0.0) - 1.0).abs() < f64::EPSILON);
        assert!(lanczos3_exact(1.0).abs() < 1e-15 && lanczos3_exact(3.0) == 0.0);
    }

    #[test]
    fn raw_encodings_convert_to_rgb() {
        let bgr = FrameInput::Raw {
            width: 2,
            height: 1,
            encoding: "bgr8".into(),
            step: 8,
            is_bigendian: false,
            data: vec![1, 2, 3, 4, 5, 6, 0, 0],
        };
        assert_eq!(decode(&bgr).unwrap().pixels, vec![3, 2, 1, 6, 5, 4]);
        let mono16 = FrameInput::Raw {
            width: 1,
            height: 1,
            encoding: "mono16".into(),
            step: 2,
            is_bigendian: true,
            data: vec![200, 7],
        };
        assert_eq!(decode(&mono16).unwrap().pixels, vec![200, 200, 200]);
    }

    #[test]
    fn bad_frames_are_described() {
        let short = FrameInput::Raw {
            width: 640,
            height: 480,
            encoding: "rgb8".into(),
            step: 1920,
            is_bigendian: false,
            data: vec![0; 30],
        };
        assert!(matches!(
            decode(&short),
            Err(FrameError::RawSize {
                needed: 921_600,
                got: 30,
                ..
            })
        ));
        let narrow = FrameInput::Raw {
            width: 4,
            height: 1,
            encoding: "rgb8".into(),
            step: 8,
            is_bigendian: false,
            data: vec![0; 12],
        };
        assert!(matches!(
            decode(&narrow),
            Err(FrameError::RawStep {
                row: 12,
                step: 8,
                ..
            })
        ));
        let yuv = FrameInput::Raw {
            width: 2,
            height: 2,
            encoding: "yuv422".into(),
            step: 4,
            is_bigendian: false,
            data: vec![0; 8],
        };
        assert_eq!(
            decode(&yuv).unwrap_err(),
            FrameError::UnknownEncoding("yuv422".into())
        );
        let garbage = FrameInput::Encoded(vec![7; 4096]);
        let error = decode(&garbage).unwrap_err();
        assert_eq!(
            error,
            FrameError::NotAnImage {
                len: 4096,
                head: vec![7; 4]
            }
        );
        assert!(
            error
                .to_string()
                .contains("neither JPEG nor PNG (starts 07 07 07 07)")
        );
        let cut = FrameInput::Encoded(vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 16]);
        assert!(matches!(
            decode(&cut),
            Err(FrameError::Jpeg(JpegError::Truncated { len: 6, .. }))
        ));
    }

    #[test]
    fn frames_come_out_at_the_requested_size() {
        let rgb: Vec<u8> = (0..64 * 48 * 3).map(|i| (i % 251) as u8).collect();
        let input = FrameInput::Raw {
            width: 64,
            height: 48,
            encoding: "rgb8".into(),
            step: 192,
            is_bigendian: false,
            data: rgb,
        };
        for fit in [Fit::Squash, Fit::CenterCrop] {
            let options = ImageOptions {
                width: 16,
                height: 16,
                fit,
                codec: ImageCodec::Png,
                ..ImageOptions::default()
            };
            let out = process(&input, &options).unwrap();
            assert_eq!((out.width_px, out.height_px), (16, 16));
        }
    }
}
