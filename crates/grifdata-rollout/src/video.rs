//! Rollouts as animated GIFs: each observation the agent saw, scaled up 4x, under a caption
//! (the agent and its instruction; at the end, success or failure), inside a frame that
//! turns green on success or red on failure at the end, with a progress strip along the
//! bottom (one tick per frame at 5 Hz, so the GIF plays at the control rate); and
//! [`VideoError`], why one could not be written.

use std::path::{Path, PathBuf};

use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbaImage};
use plotters::prelude::*;

const SCALE: usize = 4;
const BORDER: usize = 6;
/// Height of the caption band above the picture.
const CAPTION: usize = 40;

/// What plotters says when it cannot draw on a bitmap.
type DrawError = DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>;

/// Why a GIF could not be written. Each cause is part of the message, so it is not chained
/// again.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// Its folder or file could not be created.
    #[error("cannot create {}: {cause}", path.display())]
    Io {
        /// The folder or file.
        path: PathBuf,
        /// The OS error.
        cause: std::io::Error,
    },
    /// A caption could not be drawn.
    #[error("cannot draw the caption of {}: {cause}", path.display())]
    Caption {
        /// The GIF.
        path: PathBuf,
        /// The drawing error.
        cause: DrawError,
    },
    /// The GIF encoder failed.
    #[error("cannot encode {}: {cause}", path.display())]
    Encode {
        /// The GIF.
        path: PathBuf,
        /// The encoder's error.
        cause: image::ImageError,
    },
}

/// Writes `lines` in white on the dark band at the top of the RGB8 image `rgb`.
fn caption(rgb: &mut [u8], w: usize, h: usize, lines: &[String]) -> Result<(), DrawError> {
    crate::register_font();
    let area = BitMapBackend::with_buffer(rgb, (w as u32, h as u32)).into_drawing_area();
    let style = ("sans-serif", 14).into_font().color(&WHITE);
    for (k, line) in lines.iter().enumerate() {
        area.draw(&Text::new(
            line.clone(),
            (6, 4 + 17 * k as i32),
            style.clone(),
        ))?;
    }
    area.present()
}

/// `text` cut into lines of at most `width` characters at spaces (two lines at most).
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines: Vec<String> = vec![String::new()];
    for word in text.split_whitespace() {
        let last = lines.last_mut().map_or(0, |l| l.len());
        if last > 0 && last + 1 + word.len() > width {
            lines.push(String::new());
        }
        if let Some(l) = lines.last_mut() {
            if !l.is_empty() {
                l.push(' ');
            }
            l.push_str(word);
        }
    }
    lines.truncate(2);
    lines
}

/// Writes `frames` (RGB8 `w x h`) to `path`; the last frame's border says `success`.
pub(crate) fn write_gif(
    path: &Path,
    frames: &[Vec<u8>],
    w: usize,
    h: usize,
    success: bool,
    text: &str,
) -> Result<(), VideoError> {
    let encode = |cause| VideoError::Encode {
        path: path.to_path_buf(),
        cause,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|cause| VideoError::Io {
            path: dir.to_path_buf(),
            cause,
        })?;
    }
    let (fw, fh) = (w * SCALE + 2 * BORDER, CAPTION + h * SCALE + 2 * BORDER + 8);
    let chars = fw / 8;
    let file = std::fs::File::create(path).map_err(|cause| VideoError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    let mut encoder = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    encoder.set_repeat(Repeat::Infinite).map_err(encode)?;
    let n = frames.len();
    for (k, rgb) in frames.iter().enumerate() {
        let last = k + 1 == n;
        let border = match (last, success) {
            (false, _) => [90, 90, 90, 255],
            (true, true) => [40, 200, 60, 255],
            (true, false) => [220, 40, 40, 255],
        };
        // The caption band, drawn on an RGB buffer, then the frame around the picture.
        let mut band = vec![30u8; fw * CAPTION * 3];
        let mut lines = wrap(text, chars);
        if last {
            lines.truncate(1);
            lines.push(format!(
                "{} after {} ticks",
                if success { "SUCCESS" } else { "FAILURE" },
                n - 1
            ));
        }
        caption(&mut band, fw, CAPTION, &lines).map_err(|cause| VideoError::Caption {
            path: path.to_path_buf(),
            cause,
        })?;
        let mut img = RgbaImage::from_pixel(fw as u32, fh as u32, image::Rgba(border));
        for y in 0..CAPTION {
            for x in 0..fw {
                let i = (y * fw + x) * 3;
                img.put_pixel(
                    x as u32,
                    y as u32,
                    image::Rgba([band[i], band[i + 1], band[i + 2], 255]),
                );
            }
        }
        for y in 0..h * SCALE {
            for x in 0..w * SCALE {
                let i = ((y / SCALE) * w + x / SCALE) * 3;
                img.put_pixel(
                    (x + BORDER) as u32,
                    (y + BORDER + CAPTION) as u32,
                    image::Rgba([rgb[i], rgb[i + 1], rgb[i + 2], 255]),
                );
            }
        }
        // Progress strip: how far into the episode this frame is.
        let filled = (fw - 2 * BORDER) * (k + 1) / n.max(1);
        for y in fh - 6..fh - 2 {
            for x in BORDER..BORDER + filled {
                img.put_pixel(x as u32, y as u32, image::Rgba([255, 255, 255, 255]));
            }
        }
        let delay = if last { 1500 } else { 200 };
        encoder
            .encode_frame(Frame::from_parts(
                img,
                0,
                0,
                Delay::from_numer_denom_ms(delay, 1),
            ))
            .map_err(encode)?;
    }
    Ok(())
}
