//! Encoded camera frames: the bytes stored in an image column, with the pixel histogram
//! the writer folds into the image statistics.

use image::{ExtendedColorType, ImageEncoder};

use crate::error::{FormatError, Result};
use crate::stats::ChannelHistogram;

/// How frames are encoded inside the Parquet image struct.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageCodec {
    /// Baseline JPEG at the given quality (1..=100).
    Jpeg {
        /// Encoder quality.
        quality: u8,
    },
    /// Lossless PNG, what lerobot itself writes.
    Png,
}

impl Default for ImageCodec {
    fn default() -> Self {
        Self::Jpeg { quality: 90 }
    }
}

/// One encoded RGB frame.
#[derive(Debug, Clone)]
pub struct EncodedImage {
    /// A complete JPEG or PNG file.
    pub bytes: Vec<u8>,
    /// Width in pixels.
    pub width_px: u32,
    /// Height in pixels.
    pub height_px: u32,
    /// Histogram of the pixels a reader decodes from `bytes`.
    pub histogram: Box<ChannelHistogram>,
}

impl EncodedImage {
    /// Encodes interleaved RGB8 pixels.
    pub fn encode_rgb(
        rgb: &[u8],
        width_px: u32,
        height_px: u32,
        codec: ImageCodec,
    ) -> Result<Self> {
        let expected = width_px as usize * height_px as usize * 3;
        if rgb.len() != expected || width_px == 0 || height_px == 0 {
            return Err(FormatError::Image {
                message: format!(
                    "{} bytes of pixels for a {width_px}x{height_px} RGB image, expected {expected}",
                    rgb.len()
                ),
            });
        }
        let mut bytes = Vec::with_capacity(expected / 4);
        let result = match codec {
            // jpeg-encoder has SIMD paths and is about twice as fast as the `image` encoder.
            ImageCodec::Jpeg { quality } => {
                let (Ok(w), Ok(h)) = (u16::try_from(width_px), u16::try_from(height_px)) else {
                    return Err(FormatError::Image {
                        message: format!(
                            "a {width_px}x{height_px} frame is too large for JPEG (65535 at most)"
                        ),
                    });
                };
                jpeg_encoder::Encoder::new(&mut bytes, quality.clamp(1, 100))
                    .encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
                    .map_err(|e| e.to_string())
            }
            ImageCodec::Png => image::codecs::png::PngEncoder::new(&mut bytes)
                .write_image(rgb, width_px, height_px, ExtendedColorType::Rgb8)
                .map_err(|e| e.to_string()),
        };
        result.map_err(|e| FormatError::Image {
            message: format!("encoding a {width_px}x{height_px} frame failed: {e}"),
        })?;
        // Statistics describe what readers decode, so a lossy encoding is decoded once more.
        let histogram = match codec {
            ImageCodec::Png => ChannelHistogram::of_rgb(rgb),
            ImageCodec::Jpeg { .. } => ChannelHistogram::of_rgb(decode_rgb(&bytes)?.as_raw()),
        };
        Ok(Self {
            bytes,
            width_px,
            height_px,
            histogram: Box::new(histogram),
        })
    }

    /// Wraps already encoded bytes, decoding them once to learn the size and histogram.
    pub fn from_encoded(bytes: Vec<u8>) -> Result<Self> {
        let decoded = decode_rgb(&bytes)?;
        Ok(Self {
            width_px: decoded.width(),
            height_px: decoded.height(),
            histogram: Box::new(ChannelHistogram::of_rgb(decoded.as_raw())),
            bytes,
        })
    }
}

/// Decodes JPEG or PNG bytes to RGB8.
pub fn decode_rgb(bytes: &[u8]) -> Result<image::RgbImage> {
    let format = image::guess_format(bytes).map_err(|_| FormatError::Image {
        message: format!(
            "{} bytes that are neither JPEG nor PNG (no known magic number)",
            bytes.len()
        ),
    })?;
    let decoded =
        image::load_from_memory_with_format(bytes, format).map_err(|e| FormatError::Image {
            message: format!("cannot decode {format:?} image: {e}"),
        })?;
    Ok(decoded.into_rgb8())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_exactly() {
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7) as u8).collect();
        let image = EncodedImage::encode_rgb(&rgb, 4, 3, ImageCodec::Png).unwrap();
        assert_eq!(decode_rgb(&image.bytes).unwrap().as_raw(), &rgb);
        let again = EncodedImage::from_encoded(image.bytes.clone()).unwrap();
        assert_eq!(again.histogram, image.histogram);
        assert_eq!((again.width_px, again.height_px), (4, 3));
    }

    #[test]
    fn jpeg_decodes_to_the_declared_size() {
        let rgb = vec![128_u8; 16 * 8 * 3];
        let image =
            EncodedImage::encode_rgb(&rgb, 16, 8, ImageCodec::Jpeg { quality: 80 }).unwrap();
        assert_eq!(&image.bytes[..2], &[0xFF, 0xD8]);
        let decoded = decode_rgb(&image.bytes).unwrap();
        assert_eq!(decoded.dimensions(), (16, 8));
    }

    #[test]
    fn garbage_is_rejected_with_a_message() {
        let error = decode_rgb(&[1, 2, 3, 4]).unwrap_err().to_string();
        assert!(error.contains("neither JPEG nor PNG"), "{error}");
        assert!(EncodedImage::encode_rgb(&[0; 5], 2, 2, ImageCodec::Png).is_err());
    }
}
