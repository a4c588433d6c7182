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
        let bytes = match codec {
            ImageCodec::Jpeg { quality } => encode_jpeg(rgb, width_px, height_px, quality)?,
            ImageCodec::Png => {
                check_pixels(rgb, width_px, height_px)?;
                let mut bytes = Vec::with_capacity(rgb.len() / 4);
                image::codecs::png::PngEncoder::new(&mut bytes)
                    .write_image(rgb, width_px, height_px, ExtendedColorType::Rgb8)
                    .map_err(|e| encode_failed(width_px, height_px, e))?;
                bytes
            }
        };
        // Statistics describe what readers decode, so a lossy encoding is decoded once more.
        let histogram = match codec {
            ImageCodec::Png => ChannelHistogram::of_rgb(rgb),
            ImageCodec::Jpeg { .. } => stored_histogram(&bytes)?.2,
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
        let (width_px, height_px, histogram) = stored_histogram(&bytes)?;
        Ok(Self {
            width_px,
            height_px,
            histogram: Box::new(histogram),
            bytes,
        })
    }
}

/// Encodes interleaved RGB8 pixels as a baseline JPEG with jpeg-encoder (SIMD paths, about
/// twice as fast as the `image` encoder; 4:4:4 from quality 90, else 4:2:0).
pub fn encode_jpeg(rgb: &[u8], width_px: u32, height_px: u32, quality: u8) -> Result<Vec<u8>> {
    check_pixels(rgb, width_px, height_px)?;
    let (Ok(w), Ok(h)) = (u16::try_from(width_px), u16::try_from(height_px)) else {
        return Err(FormatError::Image {
            message: format!(
                "a {width_px}x{height_px} frame is too large for JPEG (65535 at most)"
            ),
        });
    };
    let mut bytes = Vec::with_capacity(rgb.len() / 4);
    jpeg_encoder::Encoder::new(&mut bytes, quality.clamp(1, 100))
        .encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| encode_failed(width_px, height_px, e))?;
    Ok(bytes)
}

fn check_pixels(rgb: &[u8], width_px: u32, height_px: u32) -> Result<()> {
    let expected = width_px as usize * height_px as usize * 3;
    if rgb.len() != expected || width_px == 0 || height_px == 0 {
        return Err(FormatError::Image {
            message: format!(
                "{} bytes of pixels for a {width_px}x{height_px} RGB image, expected {expected}",
                rgb.len()
            ),
        });
    }
    Ok(())
}

fn encode_failed(width_px: u32, height_px: u32, e: impl std::fmt::Display) -> FormatError {
    FormatError::Image {
        message: format!("encoding a {width_px}x{height_px} frame failed: {e}"),
    }
}

/// The size and histogram of what a reader decodes from `bytes`, through a pixel buffer this
/// thread keeps.
fn stored_histogram(bytes: &[u8]) -> Result<(u32, u32, ChannelHistogram)> {
    thread_local! {
        static PIXELS: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    PIXELS.with_borrow_mut(|pixels| {
        let (width, height) = decode_rgb_into(bytes, pixels)?;
        Ok((width, height, ChannelHistogram::of_rgb(pixels)))
    })
}

/// [`decode_rgb`] into a buffer the caller keeps (resized to `width * height * 3` and
/// overwritten): the same pixels, without the `image` crate's copy of the input, its second
/// header parse (Huffman tables built twice) and a fresh zeroed buffer per frame. A JPEG in
/// YCbCr or RGB is decoded here by zune-jpeg with the options `image` gives it; anything
/// else goes through [`decode_rgb`]. The test `the_direct_decode_gives_decode_rgb_pixels`
/// holds the two equal. Returns the width and height.
pub fn decode_rgb_into(bytes: &[u8], pixels: &mut Vec<u8>) -> Result<(u32, u32)> {
    use zune_core::colorspace::ColorSpace;
    if bytes.starts_with(&[0xFF, 0xD8]) {
        let options = zune_core::options::DecoderOptions::default()
            .jpeg_set_out_colorspace(ColorSpace::RGB)
            .set_strict_mode(false)
            .set_max_width(usize::MAX)
            .set_max_height(usize::MAX);
        let mut decoder = zune_jpeg::JpegDecoder::new_with_options(
            zune_core::bytestream::ZCursor::new(bytes),
            options,
        );
        let failed = |e: zune_jpeg::errors::DecodeErrors| FormatError::Image {
            message: format!("cannot decode Jpeg image: {e}"),
        };
        decoder.decode_headers().map_err(failed)?;
        let colour = decoder.input_colorspace();
        if let (Some((width, height)), Some(ColorSpace::YCbCr | ColorSpace::RGB)) =
            (decoder.dimensions(), colour)
        {
            let size = width * height * 3;
            if decoder.output_buffer_size() == Some(size) {
                pixels.resize(size, 0);
                decoder.decode_into(pixels).map_err(failed)?;
                #[allow(
                    clippy::cast_possible_truncation,
                    reason = "JPEG dimensions are at most 65535"
                )]
                return Ok((width as u32, height as u32));
            }
        }
    }
    let decoded = decode_rgb(bytes)?;
    let (width, height) = decoded.dimensions();
    pixels.clear();
    pixels.extend_from_slice(decoded.as_raw());
    Ok((width, height))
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
    fn the_direct_decode_gives_decode_rgb_pixels() {
        // Smooth and noisy frames, 4:4:4 (jpeg-encoder from quality 90) and 4:2:0, odd sizes,
        // grey, and a PNG (through the fallback).
        let mut state = 0x9E37_79B9_u32;
        let mut buffer = Vec::new();
        for (width, height, quality, grey) in [
            (128_u32, 128_u32, 90_u8, false),
            (128, 128, 75, false),
            (37, 21, 90, false),
            (64, 48, 50, true),
        ] {
            let rgb: Vec<u8> = (0..width * height * 3)
                .map(|i| {
                    state ^= state << 13;
                    state ^= state >> 17;
                    state ^= state << 5;
                    let smooth = (i % (width * 3)) * 255 / (width * 3);
                    (smooth + state % 23) as u8
                })
                .collect();
            let (bytes, grey_png) = if grey {
                let luma: Vec<u8> = rgb.iter().step_by(3).copied().collect();
                let mut jpeg = Vec::new();
                jpeg_encoder::Encoder::new(&mut jpeg, quality)
                    .encode(
                        &luma,
                        width as u16,
                        height as u16,
                        jpeg_encoder::ColorType::Luma,
                    )
                    .unwrap();
                (jpeg, None)
            } else {
                let jpeg =
                    EncodedImage::encode_rgb(&rgb, width, height, ImageCodec::Jpeg { quality })
                        .unwrap()
                        .bytes;
                let png = EncodedImage::encode_rgb(&rgb, width, height, ImageCodec::Png).unwrap();
                (jpeg, Some(png.bytes))
            };
            for bytes in std::iter::once(bytes).chain(grey_png) {
                let reference = decode_rgb(&bytes).unwrap();
                let size = decode_rgb_into(&bytes, &mut buffer).unwrap();
                assert_eq!(size, reference.dimensions());
                assert_eq!(&buffer, reference.as_raw(), "{width}x{height} q{quality}");
                let wrapped = EncodedImage::from_encoded(bytes.clone()).unwrap();
                assert_eq!(
                    *wrapped.histogram,
                    ChannelHistogram::of_rgb(reference.as_raw())
                );
            }
        }
    }

    #[test]
    fn garbage_is_rejected_with_a_message() {
        let error = decode_rgb(&[1, 2, 3, 4]).unwrap_err().to_string();
        assert!(error.contains("neither JPEG nor PNG"), "{error}");
        assert!(EncodedImage::encode_rgb(&[0; 5], 2, 2, ImageCodec::Png).is_err());
    }
}
