//! JPEG decoding for the frame path, with DCT-domain scaling.
//!
//! A 640x480 camera frame stored at 128x128 does not need all its pixels: the decoder can
//! run a reduced inverse DCT and produce 1/2, 1/4 or 1/8 of the size directly, which skips
//! most of the decoding work. [`draft_denominator`] picks the largest reduction whose output
//! still covers the target in both dimensions (Pillow's `draft` rule); the resize does the
//! rest.
//!
//! Two codecs, chosen once per process ([`Decoder::active`]):
//! - **libjpeg-turbo**, the system `libturbojpeg` (SIMD), when the build found it with
//!   `pkg-config` (`build.rs` sets `cfg(grifdata_turbojpeg)`; `apt-get install
//!   libturbojpeg0-dev`). It decodes DCT-scaled and also encodes the stored frames (about
//!   3x faster than jpeg-encoder at 128x128). The fast path.
//! - **pure Rust**: `zune-jpeg` decodes at full size (jpeg-decoder has reduced IDCTs, but
//!   its scaled decode measured slower than zune's full one: 627 against 765-814 frames/s
//!   at 2 cores in `benches/ingest.rs`), `jpeg-encoder` encodes. Always built, so a machine
//!   without the library builds and runs; `GRIFDATA_JPEG_DECODER=rust` selects it at run
//!   time.
//!
//! The two give slightly different pixels (a different IDCT size and upsampling); the test
//! `decoders::the_decoders_agree_on_the_fixture_frames` bounds the difference. The codec in
//! use is printed by `grifdata --version`.

use std::sync::OnceLock;

use grifdata_format::{EncodedImage, ImageCodec};

/// Interleaved RGB8 pixels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rgb {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub pixels: Vec<u8>,
}

/// Which JPEG decoder the frame path uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decoder {
    /// The system libjpeg-turbo (only when built with it).
    Turbo,
    /// `jpeg-decoder` (scaled) and `zune-jpeg` (full size): pure Rust.
    Rust,
}

impl Decoder {
    /// Whether this build links libjpeg-turbo.
    #[must_use]
    pub fn turbo_available() -> bool {
        cfg!(grifdata_turbojpeg)
    }

    /// The decoder of this process: libjpeg-turbo when built with it, unless the
    /// environment variable `GRIFDATA_JPEG_DECODER` is `rust`.
    #[must_use]
    pub fn active() -> Self {
        static ACTIVE: OnceLock<Decoder> = OnceLock::new();
        *ACTIVE.get_or_init(|| {
            let forced_rust = std::env::var("GRIFDATA_JPEG_DECODER").is_ok_and(|v| v == "rust");
            if Self::turbo_available() && !forced_rust {
                Self::Turbo
            } else {
                Self::Rust
            }
        })
    }

    /// A line for `--version` and provenance.
    #[must_use]
    pub fn describe(self) -> &'static str {
        match self {
            Self::Turbo => "libjpeg-turbo (system libturbojpeg, SIMD, DCT-domain scaling)",
            Self::Rust => "pure Rust (zune-jpeg, full-size decode; jpeg-encoder)",
        }
    }
}

/// The largest DCT scaling denominator (1, 2, 4 or 8) whose output still has at least
/// `target` pixels in both dimensions; 1 when there is no target or it is larger.
#[must_use]
pub fn draft_denominator(width: u32, height: u32, target: Option<(u32, u32)>) -> u32 {
    let Some((tw, th)) = target else {
        return 1;
    };
    if tw == 0 || th == 0 {
        return 1;
    }
    let scale = (width / tw).min(height / th);
    [8, 4, 2].into_iter().find(|d| scale >= *d).unwrap_or(1)
}

/// Decodes a JPEG to RGB8. libjpeg-turbo decodes at a DCT-reduced size when `target`
/// allows one (the output is then at least `target` in both dimensions, not exactly it);
/// the pure-Rust decoder always at full size.
pub fn decode(bytes: &[u8], target: Option<(u32, u32)>, decoder: Decoder) -> Result<Rgb, String> {
    let mut pixels = Vec::new();
    let (width, height) = decode_into(bytes, target, decoder, &mut pixels)?;
    Ok(Rgb {
        width,
        height,
        pixels,
    })
}

/// [`decode`] into a buffer the caller keeps: `pixels` is resized to the decoded image
/// (`width * height * 3` bytes) and overwritten, so a buffer reused frame after frame costs
/// neither an allocation nor zeroing. Returns the decoded width and height.
pub fn decode_into(
    bytes: &[u8],
    target: Option<(u32, u32)>,
    decoder: Decoder,
    pixels: &mut Vec<u8>,
) -> Result<(u32, u32), String> {
    match decoder {
        #[cfg(grifdata_turbojpeg)]
        Decoder::Turbo => turbo::decode_into(bytes, target, pixels),
        #[cfg(not(grifdata_turbojpeg))]
        Decoder::Turbo => {
            let _ = (target, pixels);
            Err("this build has no libjpeg-turbo".into())
        }
        Decoder::Rust => zune_decode_into(bytes, pixels),
    }
}

/// Encodes a stored frame. With libjpeg-turbo, a JPEG is encoded by it (the same chroma
/// subsampling as jpeg-encoder: 4:4:4 from quality 90, else 4:2:0); otherwise by
/// jpeg-encoder. Either way the histogram is of the stored bytes as
/// `grifdata_format::decode_rgb` reads them, so `validate` can check the statistics exactly.
pub fn encode(rgb: &Rgb, codec: ImageCodec, decoder: Decoder) -> Result<EncodedImage, String> {
    match codec {
        ImageCodec::Jpeg { quality } => {
            EncodedImage::from_encoded(encode_jpeg(rgb, quality, decoder)?)
        }
        ImageCodec::Png => EncodedImage::encode_rgb(&rgb.pixels, rgb.width, rgb.height, codec),
    }
    .map_err(|e| e.to_string())
}

/// The JPEG bytes [`encode`] stores, without the histogram (`benches/ingest.rs` times the
/// frame path with and without it).
pub fn encode_jpeg(rgb: &Rgb, quality: u8, decoder: Decoder) -> Result<Vec<u8>, String> {
    #[cfg(grifdata_turbojpeg)]
    if decoder == Decoder::Turbo {
        return turbo::encode(rgb, quality);
    }
    let _ = decoder;
    grifdata_format::encode_jpeg(&rgb.pixels, rgb.width, rgb.height, quality)
        .map_err(|e| e.to_string())
}

fn corrupt(bytes: &[u8], e: impl std::fmt::Display) -> String {
    format!("corrupt JPEG ({} bytes): {e}", bytes.len())
}

fn zune_decode_into(bytes: &[u8], pixels: &mut Vec<u8>) -> Result<(u32, u32), String> {
    let options = zune_core::options::DecoderOptions::new_fast()
        .jpeg_set_out_colorspace(zune_core::colorspace::ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(
        zune_core::bytestream::ZCursor::new(bytes),
        options,
    );
    decoder.decode_headers().map_err(|e| corrupt(bytes, e))?;
    let (width, height) = decoder
        .dimensions()
        .ok_or_else(|| "JPEG without dimensions".to_owned())?;
    let (width, height) = (width as u32, height as u32);
    let size = width as usize * height as usize * 3;
    if decoder.output_buffer_size() != Some(size) {
        return Err(format!(
            "JPEG decodes to {:?} bytes for {width}x{height} RGB",
            decoder.output_buffer_size()
        ));
    }
    if pixels.len() != size {
        pixels.resize(size, 0);
    }
    decoder.decode_into(pixels).map_err(|e| corrupt(bytes, e))?;
    Ok((width, height))
}

/// The system libjpeg-turbo through its `TurboJPEG` API (2.x, the one Debian 12 ships; 3.x
/// keeps these functions). One decompressor per thread.
#[cfg(grifdata_turbojpeg)]
#[allow(unsafe_code, reason = "FFI to libturbojpeg")]
mod turbo {
    use std::cell::RefCell;
    use std::ffi::{CStr, c_char, c_int, c_uchar, c_ulong, c_void};

    use super::{Rgb, corrupt, draft_denominator};

    type Handle = *mut c_void;
    const TJPF_RGB: c_int = 0;
    const TJSAMP_444: c_int = 0;
    const TJSAMP_420: c_int = 2;
    const TJFLAG_STOPONWARNING: c_int = 8192;

    #[link(name = "turbojpeg")]
    unsafe extern "C" {
        fn tjInitDecompress() -> Handle;
        fn tjDecompressHeader3(
            handle: Handle,
            jpeg: *const c_uchar,
            size: c_ulong,
            width: *mut c_int,
            height: *mut c_int,
            subsampling: *mut c_int,
            colorspace: *mut c_int,
        ) -> c_int;
        fn tjDecompress2(
            handle: Handle,
            jpeg: *const c_uchar,
            size: c_ulong,
            destination: *mut c_uchar,
            width: c_int,
            pitch: c_int,
            height: c_int,
            pixel_format: c_int,
            flags: c_int,
        ) -> c_int;
        fn tjInitCompress() -> Handle;
        fn tjCompress2(
            handle: Handle,
            source: *const c_uchar,
            width: c_int,
            pitch: c_int,
            height: c_int,
            pixel_format: c_int,
            jpeg: *mut *mut c_uchar,
            size: *mut c_ulong,
            subsampling: c_int,
            quality: c_int,
            flags: c_int,
        ) -> c_int;
        fn tjFree(buffer: *mut c_uchar);
        fn tjDestroy(handle: Handle) -> c_int;
        fn tjGetErrorStr2(handle: Handle) -> *mut c_char;
    }

    /// A compressor or decompressor handle, destroyed when dropped.
    struct Owned(Handle);

    impl Drop for Owned {
        fn drop(&mut self) {
            // SAFETY: the handle came from tjInit* and is destroyed once.
            unsafe {
                tjDestroy(self.0);
            }
        }
    }

    thread_local! {
        static DECOMPRESSOR: RefCell<Option<Owned>> = const { RefCell::new(None) };
        static COMPRESSOR: RefCell<Option<Owned>> = const { RefCell::new(None) };
    }

    /// This thread's handle in `cell`, made by `init` the first time.
    fn handle(
        cell: &RefCell<Option<Owned>>,
        init: unsafe extern "C" fn() -> Handle,
    ) -> Result<Handle, String> {
        let mut slot = cell.borrow_mut();
        if slot.is_none() {
            // SAFETY: tjInitCompress / tjInitDecompress have no preconditions.
            let made = unsafe { init() };
            if made.is_null() {
                return Err("libjpeg-turbo could not make a codec handle".to_owned());
            }
            *slot = Some(Owned(made));
        }
        Ok(slot.as_ref().map_or(std::ptr::null_mut(), |h| h.0))
    }

    pub(super) fn encode(rgb: &Rgb, quality: u8) -> Result<Vec<u8>, String> {
        let (w, h) = (rgb.width, rgb.height);
        if rgb.pixels.len() != w as usize * h as usize * 3 || w == 0 || h == 0 {
            return Err(format!(
                "{} bytes of pixels for a {w}x{h} RGB image",
                rgb.pixels.len()
            ));
        }
        let (Ok(width), Ok(height)) = (c_int::try_from(w), c_int::try_from(h)) else {
            return Err(format!("a {w}x{h} frame is too large to encode"));
        };
        let subsampling = if quality >= 90 {
            TJSAMP_444
        } else {
            TJSAMP_420
        };
        COMPRESSOR.with(|cell| {
            let handle = handle(cell, tjInitCompress)?;
            let mut out: *mut c_uchar = std::ptr::null_mut();
            let mut size: c_ulong = 0;
            // SAFETY: `rgb.pixels` holds width * height * 3 bytes (checked above); the
            // library allocates `out`, which is copied and freed with tjFree below.
            let status = unsafe {
                tjCompress2(
                    handle,
                    rgb.pixels.as_ptr(),
                    width,
                    0,
                    height,
                    TJPF_RGB,
                    &raw mut out,
                    &raw mut size,
                    subsampling,
                    c_int::from(quality.clamp(1, 100)),
                    0,
                )
            };
            let result = if status == 0 && !out.is_null() {
                let len = usize::try_from(size).map_err(|e| e.to_string())?;
                // SAFETY: the library wrote `size` bytes at `out`.
                Ok(unsafe { std::slice::from_raw_parts(out, len) }.to_vec())
            } else {
                Err(format!(
                    "encoding a {w}x{h} frame failed: {}",
                    error(handle)
                ))
            };
            if !out.is_null() {
                // SAFETY: `out` was allocated by tjCompress2.
                unsafe { tjFree(out) };
            }
            result
        })
    }

    fn error(handle: Handle) -> String {
        // SAFETY: a valid handle; the library returns a NUL-terminated static or
        // handle-owned string.
        unsafe {
            let text = tjGetErrorStr2(handle);
            if text.is_null() {
                "unknown libjpeg-turbo error".into()
            } else {
                CStr::from_ptr(text).to_string_lossy().into_owned()
            }
        }
    }

    pub(super) fn decode_into(
        bytes: &[u8],
        target: Option<(u32, u32)>,
        pixels: &mut Vec<u8>,
    ) -> Result<(u32, u32), String> {
        let size = c_ulong::try_from(bytes.len()).map_err(|e| corrupt(bytes, e))?;
        DECOMPRESSOR.with(|cell| {
            let handle = handle(cell, tjInitDecompress)?;
            let (mut width, mut height, mut subsampling, mut colorspace) = (0, 0, 0, 0);
            // SAFETY: `bytes` is valid for `size` bytes; the out pointers are locals.
            let status = unsafe {
                tjDecompressHeader3(
                    handle,
                    bytes.as_ptr(),
                    size,
                    &raw mut width,
                    &raw mut height,
                    &raw mut subsampling,
                    &raw mut colorspace,
                )
            };
            if status != 0 || width <= 0 || height <= 0 {
                return Err(corrupt(bytes, error(handle)));
            }
            let (full_w, full_h) = (width.unsigned_abs(), height.unsigned_abs());
            let denominator = draft_denominator(full_w, full_h, target);
            let (w, h) = (full_w.div_ceil(denominator), full_h.div_ceil(denominator));
            let needed = w as usize * h as usize * 3;
            if pixels.len() != needed {
                pixels.resize(needed, 0);
            }
            // SAFETY: `pixels` holds w * h * 3 bytes, the size libjpeg-turbo writes for a
            // scaling factor of 1/denominator (TJSCALED rounds up, as div_ceil does).
            let status = unsafe {
                tjDecompress2(
                    handle,
                    bytes.as_ptr(),
                    size,
                    pixels.as_mut_ptr(),
                    w as c_int,
                    0,
                    h as c_int,
                    TJPF_RGB,
                    TJFLAG_STOPONWARNING,
                )
            };
            if status != 0 {
                return Err(corrupt(bytes, error(handle)));
            }
            Ok((w, h))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_draft_rule_keeps_the_target_covered() {
        assert_eq!(draft_denominator(640, 480, Some((128, 128))), 2);
        assert_eq!(draft_denominator(640, 480, Some((64, 64))), 4);
        assert_eq!(draft_denominator(1280, 1024, Some((128, 128))), 8);
        assert_eq!(draft_denominator(640, 480, Some((256, 256))), 1);
        assert_eq!(draft_denominator(640, 480, Some((640, 480))), 1);
        assert_eq!(draft_denominator(640, 480, None), 1);
        for (w, h, tw, th) in [
            (640, 480, 128, 128),
            (333, 257, 64, 48),
            (1920, 1080, 200, 100),
        ] {
            let d = draft_denominator(w, h, Some((tw, th)));
            assert!(w.div_ceil(d) >= tw && h.div_ceil(d) >= th, "{w}x{h} / {d}");
        }
    }
}
