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
//!
//! # A frame decodes completely or it is an error
//!
//! Both decoders would rather show something than fail: given a JPEG cut short, libjpeg-turbo
//! warns and zune-jpeg (in its default mode) logs, and both fill the missing rows with grey.
//! Here a frame is returned only when every MCU row was decoded from the data; anything else
//! is a [`JpegError`], the same on both decoders:
//! - **libjpeg-turbo**: every libjpeg warning is an error (`TJFLAG_STOPONWARNING`: "Premature
//!   end of data segment", "N extraneous bytes before marker", "bad Huffman code" all mean
//!   the pixels are not what was encoded). A JPEG that does not end with the end-of-image
//!   marker (FF D9, zero padding after it aside) is decoded from a copy with the marker
//!   appended: libjpeg gives the same
//!   "Premature end of JPEG file" for a complete scan without its marker and for a cut one,
//!   but with the marker in place it warns only when the scan itself is short.
//! - **zune-jpeg**: strict mode, which turns running out of data, Huffman errors and
//!   markers inside the scan into errors instead of grey rows; and a baseline scan is read
//!   followed by one bits instead of its end marker, which no Huffman code matches, so a scan
//!   that needs more bits than it has fails at the first missing one (see
//!   `zune_decode_into`).
//!
//! An error is [`JpegError::Truncated`] when the bytes do not end with the end-of-image
//! marker, zero padding aside (a file or message cut short), else [`JpegError::Corrupt`]. A complete JPEG with
//! bytes after its end marker, or without the marker, decodes as usual; the one exception
//! is a progressive JPEG without its end marker, which zune-jpeg's strict mode refuses (it
//! cannot tell it from one cut in its last scan) and libjpeg-turbo keeps.
//!
//! Damage that leaves a valid stream (a Huffman code turned into another that
//! resynchronises within a few blocks) is seen by neither decoder; zune-jpeg alone refuses
//! some bad Huffman codes libjpeg-turbo decodes past. The tests in `tests/it/decoders.rs`
//! list the cuts and flipped bytes both refuse.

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

/// The end-of-image marker.
const EOI: [u8; 2] = [0xFF, 0xD9];

/// Where the end-of-image marker is when the bytes end with it, or with it and zero bytes
/// (camera drivers that pad their buffers). Checks the end only: O(1) for most frames.
fn end_marker(bytes: &[u8]) -> Option<usize> {
    let end = bytes
        .iter()
        .rposition(|&b| b != 0)
        .map_or(0, |last| last + 1);
    bytes[..end].ends_with(&EOI).then(|| end - EOI.len())
}

/// Why a JPEG could not be decoded, or a frame not encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JpegError {
    /// The bytes stop before the image does: they do not end with the end-of-image marker,
    /// and the header or the scan ran out of data (a file or message cut short).
    #[error(
        "JPEG cut short: its {len} bytes end before the image does, without an end-of-image marker ({decoder}: {detail})"
    )]
    Truncated {
        /// The decoder that found it.
        decoder: Decoder,
        /// Bytes of the JPEG.
        len: usize,
        /// The decoder's words.
        detail: String,
    },
    /// Bytes that are not a valid JPEG stream: a bad header, a bad Huffman code, a marker
    /// or extra bytes inside the scan, a scan that stops before its end marker.
    #[error("corrupt JPEG ({len} bytes; {decoder}: {detail})")]
    Corrupt {
        /// The decoder that found it.
        decoder: Decoder,
        /// Bytes of the JPEG.
        len: usize,
        /// The decoder's words.
        detail: String,
    },
    /// A header whose image would not decode to `width * height` RGB pixels (a colour
    /// space zune-jpeg cannot convert).
    #[error("JPEG of {width}x{height} decodes to {got:?} bytes, not the {needed} of RGB")]
    OutputSize {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// Bytes RGB needs.
        needed: usize,
        /// Bytes the decoder would write.
        got: Option<usize>,
    },
    /// libjpeg-turbo asked for in a build without it.
    #[error("this build has no libjpeg-turbo")]
    NotBuilt,
    /// libjpeg-turbo could not make a codec handle (out of memory).
    #[error("libjpeg-turbo could not make a codec handle")]
    NoHandle,
    /// A pixel buffer of another size than its image.
    #[error("{got} bytes of pixels for a {width}x{height} RGB image")]
    PixelCount {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// Bytes held.
        got: usize,
    },
    /// Dimensions the codec cannot represent.
    #[error("a {width}x{height} frame is too large to encode")]
    TooLarge {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
    },
    /// The encoder failed.
    #[error("encoding a {width}x{height} frame failed: {detail}")]
    Encode {
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
        /// The encoder's words.
        detail: String,
    },
}

impl JpegError {
    /// The error for a decode of `bytes` that failed with the decoder's words `detail`:
    /// [`Self::Truncated`] when the bytes do not end with the end-of-image marker (zero
    /// bytes after it aside), else [`Self::Corrupt`].
    fn failed(decoder: Decoder, bytes: &[u8], detail: impl std::fmt::Display) -> Self {
        // zune-jpeg quotes some of its messages and ends others with a newline.
        let detail = detail.to_string().trim().trim_matches('"').to_owned();
        let len = bytes.len();
        if end_marker(bytes).is_some() {
            Self::Corrupt {
                decoder,
                len,
                detail,
            }
        } else {
            Self::Truncated {
                decoder,
                len,
                detail,
            }
        }
    }
}

/// Which JPEG decoder the frame path uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decoder {
    /// The system libjpeg-turbo (only when built with it).
    Turbo,
    /// `zune-jpeg` (full size) and `jpeg-encoder`: pure Rust.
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

impl std::fmt::Display for Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Turbo => "libjpeg-turbo",
            Self::Rust => "zune-jpeg",
        })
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
pub fn decode(
    bytes: &[u8],
    target: Option<(u32, u32)>,
    decoder: Decoder,
) -> Result<Rgb, JpegError> {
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
/// neither an allocation nor zeroing. Returns the decoded width and height; on an error the
/// buffer's contents are unspecified.
pub fn decode_into(
    bytes: &[u8],
    target: Option<(u32, u32)>,
    decoder: Decoder,
    pixels: &mut Vec<u8>,
) -> Result<(u32, u32), JpegError> {
    match decoder {
        #[cfg(grifdata_turbojpeg)]
        Decoder::Turbo => turbo::decode_into(bytes, target, pixels),
        #[cfg(not(grifdata_turbojpeg))]
        Decoder::Turbo => {
            let _ = (target, pixels);
            Err(JpegError::NotBuilt)
        }
        Decoder::Rust => zune_decode_into(bytes, pixels),
    }
}

/// Encodes a stored frame. With libjpeg-turbo, a JPEG is encoded by it (the same chroma
/// subsampling as jpeg-encoder: 4:4:4 from quality 90, else 4:2:0); otherwise by
/// jpeg-encoder. Either way the histogram is of the stored bytes as
/// `grifdata_format::decode_rgb` reads them, so `validate` can check the statistics exactly.
pub fn encode(rgb: &Rgb, codec: ImageCodec, decoder: Decoder) -> Result<EncodedImage, JpegError> {
    match codec {
        ImageCodec::Jpeg { quality } => {
            EncodedImage::from_encoded(encode_jpeg(rgb, quality, decoder)?)
        }
        ImageCodec::Png => EncodedImage::encode_rgb(&rgb.pixels, rgb.width, rgb.height, codec),
    }
    .map_err(|e| encode_failed(rgb, e))
}

fn encode_failed(rgb: &Rgb, e: impl std::fmt::Display) -> JpegError {
    JpegError::Encode {
        width: rgb.width,
        height: rgb.height,
        detail: e.to_string(),
    }
}

/// The JPEG bytes [`encode`] stores, without the histogram (`benches/ingest.rs` times the
/// frame path with and without it).
pub fn encode_jpeg(rgb: &Rgb, quality: u8, decoder: Decoder) -> Result<Vec<u8>, JpegError> {
    #[cfg(grifdata_turbojpeg)]
    if decoder == Decoder::Turbo {
        return turbo::encode(rgb, quality);
    }
    let _ = decoder;
    grifdata_format::encode_jpeg(&rgb.pixels, rgb.width, rgb.height, quality)
        .map_err(|e| encode_failed(rgb, e))
}

/// zune-jpeg in strict mode: where its default mode logs a premature end of data, a bad
/// Huffman code or a marker inside the scan and fills the rest with grey, strict mode
/// returns the error.
///
/// A baseline JPEG is read as its scan without the end-of-image marker (and any zero
/// padding after it), followed by
/// [`ONE_BITS`] ([`Padded`]: no copy). Meeting the marker inside the scan, zune-jpeg would
/// decode the rest from zero bits without a word, even in strict mode; meeting the end of
/// the data, it pads with up to 4 zero bytes before it fails, so the loss of the last bytes
/// would go unseen. One bits instead are no Huffman code (JPEG has no all-ones code), so a
/// scan that needs a single bit more than it has, cut short or thrown off by a damaged
/// byte, fails there, as libjpeg-turbo's "premature end of data segment" does; a complete
/// scan never reads them. A progressive JPEG is read as it is: strict mode requires the
/// end marker after its last scan, which a JPEG cut short does not have.
fn zune_decode_into(bytes: &[u8], pixels: &mut Vec<u8>) -> Result<(u32, u32), JpegError> {
    let failed = |e| JpegError::failed(Decoder::Rust, bytes, e);
    let input = if is_progressive(bytes) {
        Padded {
            data: bytes,
            pad: &[],
            position: 0,
        }
    } else {
        Padded {
            data: end_marker(bytes).map_or(bytes, |at| &bytes[..at]),
            pad: &ONE_BITS,
            position: 0,
        }
    };
    let options = zune_core::options::DecoderOptions::new_fast()
        .set_strict_mode(true)
        .jpeg_set_out_colorspace(zune_core::colorspace::ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(input, options);
    decoder.decode_headers().map_err(failed)?;
    let Some((width, height)) = decoder.dimensions() else {
        return Err(JpegError::failed(
            Decoder::Rust,
            bytes,
            "a header without dimensions",
        ));
    };
    let (width, height) = (width as u32, height as u32);
    let size = width as usize * height as usize * 3;
    if decoder.output_buffer_size() != Some(size) {
        return Err(JpegError::OutputSize {
            width,
            height,
            needed: size,
            got: decoder.output_buffer_size(),
        });
    }
    if pixels.len() != size {
        pixels.resize(size, 0);
    }
    decoder.decode_into(pixels).map_err(failed)?;
    Ok((width, height))
}

/// 128 entropy-coded one bits (sixteen 0xFF bytes, each stuffed with a 0x00), read after a
/// baseline scan: see [`zune_decode_into`].
const ONE_BITS: [u8; 32] = [
    0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF,
    0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0, 0xFF, 0,
];

/// `data` and then `pad`, read as one stream (zune-jpeg reads any `BufRead + Seek`).
struct Padded<'a> {
    data: &'a [u8],
    pad: &'static [u8],
    position: usize,
}

impl Padded<'_> {
    /// The bytes from the position to the end of the part it is in.
    fn rest(&self) -> &[u8] {
        match self.position.checked_sub(self.data.len()) {
            None => &self.data[self.position..],
            Some(into_pad) => self.pad.get(into_pad..).unwrap_or_default(),
        }
    }
}

impl std::io::Read for Padded<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let rest = self.rest();
        let n = rest.len().min(buf.len());
        buf[..n].copy_from_slice(&rest[..n]);
        self.position += n;
        Ok(n)
    }
}

impl std::io::BufRead for Padded<'_> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        Ok(self.rest())
    }

    fn consume(&mut self, amount: usize) {
        self.position += amount;
    }
}

impl std::io::Seek for Padded<'_> {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        let end = self.data.len() + self.pad.len();
        let (base, offset) = match to {
            std::io::SeekFrom::Start(n) => (0, i64::try_from(n).unwrap_or(i64::MAX)),
            std::io::SeekFrom::End(n) => (end, n),
            std::io::SeekFrom::Current(n) => (self.position, n),
        };
        let target = isize::try_from(offset)
            .ok()
            .and_then(|offset| base.checked_add_signed(offset))
            .ok_or_else(|| std::io::Error::other("seek outside the JPEG"))?;
        self.position = target.min(end);
        Ok(self.position as u64)
    }
}

/// Whether the frame header of a JPEG is progressive (SOF2, SOF6, SOF10 or SOF14), from its
/// marker segments; false when none is found before the data runs out.
fn is_progressive(bytes: &[u8]) -> bool {
    let mut at = 2;
    while let (Some(&0xFF), Some(&marker), Some(high), Some(low)) = (
        bytes.get(at),
        bytes.get(at + 1),
        bytes.get(at + 2),
        bytes.get(at + 3),
    ) {
        match marker {
            0xC2 | 0xC6 | 0xCA | 0xCE => return true,
            0xC0..=0xCF if marker != 0xC4 && marker != 0xC8 && marker != 0xCC => return false,
            0xDA | 0xD9 => return false,
            // A fill byte before a marker.
            0xFF => at += 1,
            _ => at += 2 + usize::from(u16::from_be_bytes([*high, *low])),
        }
    }
    false
}

/// The system libjpeg-turbo through its `TurboJPEG` API (2.x, the one Debian 12 ships; 3.x
/// keeps these functions). One decompressor per thread.
#[cfg(grifdata_turbojpeg)]
#[allow(unsafe_code, reason = "FFI to libturbojpeg")]
mod turbo {
    use std::cell::RefCell;
    use std::ffi::{CStr, c_char, c_int, c_uchar, c_ulong, c_void};

    use super::{Decoder, EOI, JpegError, Rgb, draft_denominator, end_marker};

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
    ) -> Result<Handle, JpegError> {
        let mut slot = cell.borrow_mut();
        if slot.is_none() {
            // SAFETY: tjInitCompress / tjInitDecompress have no preconditions.
            let made = unsafe { init() };
            if made.is_null() {
                return Err(JpegError::NoHandle);
            }
            *slot = Some(Owned(made));
        }
        Ok(slot.as_ref().map_or(std::ptr::null_mut(), |h| h.0))
    }

    pub(super) fn encode(rgb: &Rgb, quality: u8) -> Result<Vec<u8>, JpegError> {
        encode_with(rgb, quality, 0)
    }

    /// A progressive JPEG, for the tests (no encoder of the build writes one otherwise).
    #[cfg(test)]
    pub(super) fn encode_progressive(rgb: &Rgb, quality: u8) -> Result<Vec<u8>, JpegError> {
        const TJFLAG_PROGRESSIVE: c_int = 16384;
        encode_with(rgb, quality, TJFLAG_PROGRESSIVE)
    }

    fn encode_with(rgb: &Rgb, quality: u8, flags: c_int) -> Result<Vec<u8>, JpegError> {
        let (w, h) = (rgb.width, rgb.height);
        if rgb.pixels.len() != w as usize * h as usize * 3 || w == 0 || h == 0 {
            return Err(JpegError::PixelCount {
                width: w,
                height: h,
                got: rgb.pixels.len(),
            });
        }
        let (Ok(width), Ok(height)) = (c_int::try_from(w), c_int::try_from(h)) else {
            return Err(JpegError::TooLarge {
                width: w,
                height: h,
            });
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
                    flags,
                )
            };
            let result = if status == 0 && !out.is_null() {
                // SAFETY: the library wrote `size` bytes at `out` (a c_ulong is a usize on
                // every target libjpeg-turbo supports).
                Ok(unsafe { std::slice::from_raw_parts(out, size as usize) }.to_vec())
            } else {
                Err(JpegError::Encode {
                    width: w,
                    height: h,
                    detail: error(handle),
                })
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

    /// Decodes `bytes`, appending the end-of-image marker to a copy when they do not end
    /// with it (see the module's documentation): then every warning means data missing or
    /// wrong, and `TJFLAG_STOPONWARNING` makes it an error.
    pub(super) fn decode_into(
        bytes: &[u8],
        target: Option<(u32, u32)>,
        pixels: &mut Vec<u8>,
    ) -> Result<(u32, u32), JpegError> {
        if end_marker(bytes).is_some() {
            return decode_ended(bytes, bytes, target, pixels);
        }
        let mut ended = Vec::with_capacity(bytes.len() + EOI.len());
        ended.extend_from_slice(bytes);
        ended.extend_from_slice(&EOI);
        decode_ended(&ended, bytes, target, pixels)
    }

    /// Decodes `bytes`, a JPEG that ends with its end-of-image marker; errors are
    /// described as of `original`, the source's bytes.
    fn decode_ended(
        bytes: &[u8],
        original: &[u8],
        target: Option<(u32, u32)>,
        pixels: &mut Vec<u8>,
    ) -> Result<(u32, u32), JpegError> {
        let failed = |detail: String| JpegError::failed(Decoder::Turbo, original, detail);
        let Ok(size) = c_ulong::try_from(bytes.len()) else {
            return Err(failed(format!(
                "{} bytes are more than libjpeg-turbo reads",
                bytes.len()
            )));
        };
        DECOMPRESSOR.with(|cell| {
            let handle = handle(cell, tjInitDecompress)?;
            let result = decompress(handle, bytes, size, target, pixels).map_err(failed);
            if result.is_err() {
                // A failed tjDecompressHeader3 leaves the handle mid-header: the next frame
                // on this thread would fail too ("a header declaring 0x0 pixels"). A fresh
                // one is made for it.
                drop(cell.borrow_mut().take());
            }
            result
        })
    }

    /// Reads the header and decodes: the image's size, or libjpeg-turbo's words.
    // Free text: libjpeg-turbo's own message (`tjGetErrorStr2`), which becomes the `detail`
    // of a `JpegError::Truncated` or `Corrupt` (`JpegError::failed` picks which).
    fn decompress(
        handle: Handle,
        bytes: &[u8],
        size: c_ulong,
        target: Option<(u32, u32)>,
        pixels: &mut Vec<u8>,
    ) -> Result<(u32, u32), String> {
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
        if status != 0 {
            return Err(error(handle));
        }
        if width <= 0 || height <= 0 {
            return Err(format!("a header declaring {width}x{height} pixels"));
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
        // Nonzero on an error and, with TJFLAG_STOPONWARNING, on the first warning.
        if status != 0 {
            return Err(error(handle));
        }
        Ok((w, h))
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

/// Progressive JPEGs (written here by libjpeg-turbo: no fixture is progressive) decode on
/// both decoders, and one cut short is refused by both; without its end marker, only
/// libjpeg-turbo keeps it.
#[cfg(all(test, grifdata_turbojpeg))]
mod progressive {
    use super::*;

    #[test]
    fn progressive_frames_decode_and_cut_ones_are_truncated() {
        let (width, height) = (96_u32, 64_u32);
        let pixels = (0..width * height * 3)
            .map(|i| ((i % 251) ^ (i / 307)) as u8)
            .collect();
        let rgb = Rgb {
            width,
            height,
            pixels,
        };
        let bytes = turbo::encode_progressive(&rgb, 90).unwrap();
        assert!(is_progressive(&bytes));
        assert!(!is_progressive(&turbo::encode(&rgb, 90).unwrap()));
        let turbo = decode(&bytes, None, Decoder::Turbo).unwrap();
        let rust = decode(&bytes, None, Decoder::Rust).unwrap();
        assert_eq!((rust.width, rust.height), (width, height));
        let worst = turbo
            .pixels
            .iter()
            .zip(&rust.pixels)
            .map(|(a, b)| a.abs_diff(*b))
            .max();
        assert!(worst <= Some(8), "the decoders differ by {worst:?}");
        let with_trailer = [bytes.as_slice(), b"trailer"].concat();
        for decoder in [Decoder::Turbo, Decoder::Rust] {
            assert!(decode(&with_trailer, None, decoder).is_ok(), "{decoder}");
            for cut in [bytes.len() / 10, bytes.len() * 6 / 10, bytes.len() - 3] {
                let error = decode(&bytes[..cut], None, decoder);
                assert!(
                    matches!(error, Err(JpegError::Truncated { len, .. }) if len == cut),
                    "{decoder}, cut at {cut} of {}: {error:?}",
                    bytes.len()
                );
            }
        }
        let unended = &bytes[..bytes.len() - 2];
        assert_eq!(decode(unended, None, Decoder::Turbo), Ok(turbo));
        assert!(matches!(
            decode(unended, None, Decoder::Rust),
            Err(JpegError::Truncated { .. })
        ));
    }
}
