//! One camera frame from source bytes to the stored image: decode (JPEG by [`jpeg`], DCT-scaled
//! toward the output size; PNG with `image`; raw ROS encodings by hand), resize with
//! `fast_image_resize` (SIMD Lanczos3), encode.
//! This is the hot path of ingest; `benches/ingest.rs` measures it as the "ceiling".

use fast_image_resize as fir;
use grifdata_format::{EncodedImage, ImageCodec};

use crate::jpeg;
pub use crate::jpeg::Rgb;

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
}

impl Default for ImageOptions {
    fn default() -> Self {
        Self {
            width: 128,
            height: 128,
            fit: Fit::Squash,
            codec: ImageCodec::Jpeg { quality: 90 },
        }
    }
}

/// Decodes a frame to RGB8 at its full size.
pub fn decode(input: &FrameInput) -> Result<Rgb, String> {
    decode_with(input, None, jpeg::Decoder::active())
}

/// Decodes a frame to RGB8 with a chosen JPEG decoder; a JPEG is decoded DCT-reduced when
/// the result still covers `target` (see [`jpeg::draft_denominator`]), so the output may be
/// larger than `target`.
pub fn decode_with(
    input: &FrameInput,
    target: Option<(u32, u32)>,
    decoder: jpeg::Decoder,
) -> Result<Rgb, String> {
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
) -> Result<Rgb, String> {
    if bytes.starts_with(&[0xFF, 0xD8]) {
        return jpeg::decode(bytes, target, decoder);
    }
    if bytes.starts_with(b"\x89PNG") {
        let image = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
            .map_err(|e| format!("corrupt PNG ({} bytes): {e}", bytes.len()))?
            .into_rgb8();
        return Ok(Rgb {
            width: image.width(),
            height: image.height(),
            pixels: image.into_raw(),
        });
    }
    let head: Vec<String> = bytes.iter().take(4).map(|b| format!("{b:02x}")).collect();
    Err(format!(
        "{} bytes that are neither JPEG nor PNG (starts {})",
        bytes.len(),
        head.join(" ")
    ))
}

/// Raw ROS encodings ingest understands.
pub const RAW_ENCODINGS: &[&str] = &[
    "rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16", "8UC1", "8UC3", "8UC4",
];

fn raw_to_rgb(
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    is_bigendian: bool,
    data: &[u8],
) -> Result<Rgb, String> {
    let channels: usize = match encoding {
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "8UC4" => 4,
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        other => {
            return Err(format!(
                "unknown image encoding {other:?}; supported: {}",
                RAW_ENCODINGS.join(", ")
            ));
        }
    };
    let (w, h) = (width as usize, height as usize);
    let row = w * channels;
    let step = step as usize;
    if w == 0 || h == 0 || step < row || data.len() < step * (h - 1) + row {
        return Err(format!(
            "{width}x{height} {encoding} image with step {step} needs {} bytes, the message has {}",
            (step.max(row)) * h,
            data.len()
        ));
    }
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
pub fn resize(rgb: Rgb, options: &ImageOptions) -> Result<Rgb, String> {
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
) -> Result<Rgb, String> {
    thread_local! {
        static RESIZER: std::cell::RefCell<fir::Resizer> =
            std::cell::RefCell::new(fir::Resizer::new());
    }
    let source = fir::images::ImageRef::new(width, height, pixels, fir::PixelType::U8x3)
        .map_err(|e| format!("bad pixel buffer: {e}"))?;
    let mut target = fir::images::Image::new(options.width, options.height, fir::PixelType::U8x3);
    let mut resize_options =
        fir::ResizeOptions::new().resize_alg(fir::ResizeAlg::Convolution(lanczos3()));
    if options.fit == Fit::CenterCrop {
        resize_options = resize_options.fit_into_destination(Some((0.5, 0.5)));
    }
    RESIZER
        .with_borrow_mut(|resizer| resizer.resize(&source, &mut target, &resize_options))
        .map_err(|e| format!("resize failed: {e}"))?;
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

/// Decode, resize and encode one frame, with this process's JPEG decoder.
pub fn process(input: &FrameInput, options: &ImageOptions) -> Result<EncodedImage, String> {
    process_with(input, options, jpeg::Decoder::active())
}

/// The decoded and resized pixels of one frame, before encoding.
pub fn pixels(
    input: &FrameInput,
    options: &ImageOptions,
    decoder: jpeg::Decoder,
) -> Result<Rgb, String> {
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
            let (width, height) = jpeg::decode_into(bytes, target, decoder, buffer)?;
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
) -> Result<EncodedImage, String> {
    jpeg::encode(&pixels(input, options, decoder)?, options.codec, decoder)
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
        assert!(decode(&short).unwrap_err().contains("the message has 30"));
        let yuv = FrameInput::Raw {
            width: 2,
            height: 2,
            encoding: "yuv422".into(),
            step: 4,
            is_bigendian: false,
            data: vec![0; 8],
        };
        assert!(
            decode(&yuv)
                .unwrap_err()
                .contains("unknown image encoding \"yuv422\"")
        );
        let garbage = FrameInput::Encoded(vec![7; 4096]);
        assert!(
            decode(&garbage)
                .unwrap_err()
                .contains("neither JPEG nor PNG")
        );
        let cut = FrameInput::Encoded(vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 16]);
        assert!(decode(&cut).unwrap_err().contains("corrupt JPEG"));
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
            };
            let out = process(&input, &options).unwrap();
            assert_eq!((out.width_px, out.height_px), (16, 16));
        }
    }
}
