//! The two JPEG decoders (libjpeg-turbo, pure Rust) give the same frames, within a bound.

use grifdata_ingest::ImageOptions;
use grifdata_ingest::frame::{FrameError, FrameInput, decode_with, pixels, process_with};
use grifdata_ingest::jpeg::{Decoder, JpegError};

fn fixture_frames() -> Vec<Vec<u8>> {
    let dir = grifdata_testdata::path(
        "bridge_raw/bridge_data_v2/fixture_toykitchen1/put_cup_in_sink/01/2024-03-05_11-02-48/raw/traj_group0/traj0/images0",
    );
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 10,
        "{} frames in {}",
        files.len(),
        dir.display()
    );
    files.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

/// Where the scan of a baseline JPEG starts (the byte after its SOS segment) and where its
/// end-of-image marker is.
pub(crate) fn scan_span(bytes: &[u8]) -> (usize, usize) {
    let mut at = 2;
    loop {
        assert_eq!(bytes[at], 0xFF, "a marker at {at}");
        let marker = bytes[at + 1];
        at += 2 + usize::from(u16::from_be_bytes([bytes[at + 2], bytes[at + 3]]));
        if marker == 0xDA {
            break;
        }
    }
    assert!(bytes.ends_with(&[0xFF, 0xD9]));
    (at, bytes.len() - 2)
}

/// How far apart two equal-size pixel buffers are: the mean absolute difference, the
/// largest, and the share of bytes more than 16 grey levels apart.
fn difference(a: &[u8], b: &[u8]) -> (f64, u8, f64) {
    assert_eq!(a.len(), b.len());
    let (mut sum, mut max, mut far) = (0_u64, 0_u8, 0_usize);
    for (x, y) in a.iter().zip(b) {
        let d = x.abs_diff(*y);
        sum += u64::from(d);
        max = max.max(d);
        far += usize::from(d > 16);
    }
    let n = a.len() as f64;
    (sum as f64 / n, max, far as f64 / n)
}

#[test]
fn libjpeg_turbo_scales_in_the_dct_domain_and_the_pure_rust_decoder_does_not() {
    let frame = FrameInput::Encoded(fixture_frames().remove(0));
    let full = decode_with(&frame, Some((128, 128)), Decoder::Rust).unwrap();
    assert_eq!((full.width, full.height), (640, 480));
    if !Decoder::turbo_available() {
        return;
    }
    let size = |target| {
        let rgb = decode_with(&frame, target, Decoder::Turbo).unwrap();
        (rgb.width, rgb.height)
    };
    assert_eq!(size(None), (640, 480));
    assert_eq!(size(Some((128, 128))), (320, 240));
    assert_eq!(size(Some((64, 48))), (80, 60));
    // Larger than the source: a full decode.
    assert_eq!(size(Some((800, 600))), (640, 480));
}

/// Measured on the 13 fixture frames (2026-12-18, Debian's libjpeg-turbo 2.1.5): full-size
/// decodes differ by mean 0.015 and at most 3 levels; the stored 128x128 frames (decoded
/// at 1/2 by libjpeg-turbo, at full size by zune-jpeg, then resized) by mean 0.27, at most
/// 34 at sharp colour edges.
#[test]
fn the_decoders_agree_on_the_fixture_frames() {
    if !Decoder::turbo_available() {
        eprintln!("this build has no libjpeg-turbo: only the pure-Rust decoder to compare");
        return;
    }
    let options = ImageOptions::default();
    for bytes in fixture_frames() {
        let frame = FrameInput::Encoded(bytes);
        let a = decode_with(&frame, None, Decoder::Turbo).unwrap();
        let b = decode_with(&frame, None, Decoder::Rust).unwrap();
        let (mean, max, _) = difference(&a.pixels, &b.pixels);
        assert!(
            mean < 0.1 && max <= 8,
            "full size: mean {mean:.3}, max {max}"
        );
        // The pixels to store: decoded, scaled and resized to 128x128.
        let a = pixels(&frame, &options, Decoder::Turbo).unwrap();
        let b = pixels(&frame, &options, Decoder::Rust).unwrap();
        let (mean, max, far) = difference(&a.pixels, &b.pixels);
        assert!(
            mean < 0.6 && max <= 64 && far < 0.005,
            "128x128: mean {mean:.3}, max {max}, {:.2}% more than 16 apart",
            far * 100.0
        );
        // And the stored JPEGs, each codec's own encoding, as a reader decodes them.
        let stored = |decoder| {
            let image = process_with(&frame, &options, decoder).unwrap();
            assert_eq!((image.width_px, image.height_px), (128, 128));
            grifdata_format::decode_rgb(&image.bytes)
                .unwrap()
                .into_raw()
        };
        let (mean, _, far) = difference(&stored(Decoder::Turbo), &stored(Decoder::Rust));
        assert!(
            mean < 1.5 && far < 0.01,
            "stored frames: mean {mean:.3}, {:.2}% more than 16 apart",
            far * 100.0
        );
    }
}

/// The decoders this build has.
fn decoders() -> Vec<Decoder> {
    if Decoder::turbo_available() {
        vec![Decoder::Turbo, Decoder::Rust]
    } else {
        vec![Decoder::Rust]
    }
}

/// Decodes `bytes` with `decoder` both ways ingest can: at full size, and to the stored
/// 128x128 frame (DCT-scaled by libjpeg-turbo); the two results' errors.
fn both_ways(bytes: &[u8], decoder: Decoder) -> [Option<FrameError>; 2] {
    let frame = FrameInput::Encoded(bytes.to_vec());
    [
        decode_with(&frame, None, decoder).err(),
        process_with(&frame, &ImageOptions::default(), decoder).err(),
    ]
}

/// A frame cut short is an error on both decoders, wherever the cut is: inside the header,
/// early in the scan, at 60% of it, and just before the end marker (the last scan byte and
/// the marker gone).
#[test]
fn a_frame_cut_short_is_truncated_on_every_decoder() {
    for (index, bytes) in fixture_frames().iter().enumerate() {
        let (scan, end) = scan_span(bytes);
        let cuts = [
            ("inside the header", scan / 2),
            ("early in the scan", scan + (end - scan) / 50),
            ("at 60% of the scan", scan + (end - scan) * 6 / 10),
            ("just before the end marker", end - 1),
        ];
        for (place, cut) in cuts {
            for decoder in decoders() {
                for error in both_ways(&bytes[..cut], decoder) {
                    assert!(
                        matches!(
                            &error,
                            Some(FrameError::Jpeg(JpegError::Truncated { decoder: d, len, .. }))
                                if *d == decoder && *len == cut
                        ),
                        "frame {index} cut {place} ({cut} of {} bytes), {decoder}: {error:?}",
                        bytes.len()
                    );
                }
            }
        }
    }
}

/// Damaged scan bytes that leave the scan needing more data than it has, or that make a
/// marker inside it, are corrupt on both decoders. (Some damage goes unseen by either: a
/// Huffman code turned into another valid one resynchronises within a few blocks.)
#[test]
fn flipped_scan_bytes_are_corrupt_on_every_decoder() {
    let bytes = fixture_frames().remove(0);
    let (scan, end) = scan_span(&bytes);
    // Measured on im_0.jpg: each of these is caught by both decoders, the 30% one as a
    // marker inside the scan (a 00 turned into a marker code after an FF).
    for (percent, mask) in [(5, 0x01), (20, 0x80), (30, 0x01), (75, 0x10), (99, 0x01)] {
        let at = scan + (end - scan) * percent / 100;
        let mut damaged = bytes.clone();
        damaged[at] ^= mask;
        // And the same padded with zeros, as some camera drivers send their buffers.
        let padded = [damaged.as_slice(), &[0; 64]].concat();
        for decoder in decoders() {
            for damaged in [&damaged, &padded] {
                for error in both_ways(damaged, decoder) {
                    assert!(
                        matches!(
                            &error,
                            Some(FrameError::Jpeg(JpegError::Corrupt { decoder: d, len, .. }))
                                if *d == decoder && *len == damaged.len()
                        ),
                        "byte {at} ({percent}% of the scan) ^ {mask:#04x} of {} bytes, {decoder}: {error:?}",
                        damaged.len()
                    );
                }
            }
        }
    }
}

/// Complete frames are kept whatever follows their scan: no end marker, or bytes after
/// it. The pixels are those of the untouched file.
#[test]
fn complete_frames_without_an_end_marker_or_with_bytes_after_it_decode_the_same() {
    let options = ImageOptions::default();
    for (index, bytes) in fixture_frames().iter().enumerate() {
        let (_, end) = scan_span(bytes);
        let variants = [
            ("without its end marker", bytes[..end].to_vec()),
            ("with zeros after it", [bytes.as_slice(), &[0; 16]].concat()),
            (
                "with text after it",
                [bytes.as_slice(), b"trailer"].concat(),
            ),
        ];
        for decoder in decoders() {
            let frame = FrameInput::Encoded(bytes.clone());
            let full = decode_with(&frame, None, decoder).unwrap();
            let stored = pixels(&frame, &options, decoder).unwrap();
            for (what, variant) in &variants {
                let frame = FrameInput::Encoded(variant.clone());
                let same = decode_with(&frame, None, decoder).is_ok_and(|rgb| rgb == full)
                    && pixels(&frame, &options, decoder).is_ok_and(|rgb| rgb == stored);
                assert!(same, "frame {index} {what}, {decoder}");
            }
        }
    }
}

/// A libjpeg-turbo handle whose header read failed is replaced: the next frame on the
/// thread decodes (it used to fail with "a header declaring 0x0 pixels").
#[test]
fn a_good_frame_after_a_frame_cut_in_its_header_decodes() {
    let bytes = fixture_frames().remove(0);
    let (scan, _) = scan_span(&bytes);
    for decoder in decoders() {
        let good = FrameInput::Encoded(bytes.clone());
        let cut = FrameInput::Encoded(bytes[..scan / 2].to_vec());
        assert!(decode_with(&cut, None, decoder).is_err());
        let rgb = decode_with(&good, None, decoder);
        assert!(rgb.is_ok(), "{decoder}: {rgb:?}");
    }
}

/// A PNG cut short or damaged is corrupt too (the png decoder checks lengths and CRCs).
#[test]
fn a_png_cut_short_or_damaged_is_corrupt() {
    let frame = FrameInput::Encoded(fixture_frames().remove(0));
    let rgb = decode_with(&frame, None, Decoder::Rust).unwrap();
    let png = grifdata_format::EncodedImage::encode_rgb(
        &rgb.pixels,
        rgb.width,
        rgb.height,
        grifdata_format::ImageCodec::Png,
    )
    .unwrap()
    .bytes;
    let whole = decode_with(&FrameInput::Encoded(png.clone()), None, Decoder::Rust).unwrap();
    assert_eq!(whole, rgb, "PNG is lossless");
    let mut damaged = png.clone();
    damaged[png.len() * 6 / 10] ^= 0x10;
    for (what, bytes) in [
        ("cut in the header", png[..40].to_vec()),
        ("cut at 60%", png[..png.len() * 6 / 10].to_vec()),
        (
            "cut in the last chunk's CRC",
            png[..png.len() - 14].to_vec(),
        ),
        ("a flipped byte", damaged),
    ] {
        let len = bytes.len();
        let error = decode_with(&FrameInput::Encoded(bytes), None, Decoder::Rust);
        assert!(
            matches!(&error, Err(FrameError::Png { len: l, .. }) if *l == len),
            "{what}: {error:?}"
        );
    }
}

/// Every JPEG of the test data (the BridgeData trees) decodes completely on every decoder:
/// the completeness rules refuse no real frame.
#[test]
fn every_fixture_jpeg_decodes_on_every_decoder() {
    fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|e| e == "jpg" || e == "jpeg") {
                out.push(path);
            }
        }
    }
    let mut files = Vec::new();
    walk(&grifdata_testdata::path(""), &mut files);
    assert!(files.len() >= 100, "{} JPEGs", files.len());
    for file in files {
        let bytes = std::fs::read(&file).unwrap();
        for decoder in decoders() {
            let errors = both_ways(&bytes, decoder);
            assert!(
                errors.iter().all(Option::is_none),
                "{}, {decoder}: {errors:?}",
                file.display()
            );
        }
    }
}

/// BLAKE3 of every stored frame of [`portable_ingest`], in order. The same on a build with
/// libjpeg-turbo and one without (CI runs this test in both): what makes the demo's table
/// independent of the build. A change of zune-jpeg, jpeg-encoder, `fast_image_resize` or the
/// frame path changes it; then the demo's table in the README is remade too.
const PORTABLE_FRAMES_BLAKE3: &str =
    "c7de4de0c6338e8c234a14b6120313199e386dd2fd10292bf531a2da59f7a953";

/// The stored frames of a BridgeData trajectory (real 640x480 photos) and an MCAP log with
/// JPEG frames, each ingested at 64x64 with the codecs of `jpeg`.
fn portable_ingest(jpeg: grifdata_ingest::JpegPath) -> String {
    let dir = tempfile::tempdir().unwrap();
    let mut hasher = blake3::Hasher::new();
    for (i, source) in [
        "bridge_raw/bridge_data_v2/fixture_toykitchen1/put_cup_in_sink/01/2024-03-05_11-02-48",
        "corpus/w1_jpeg_zstd_chunked.mcap",
    ]
    .iter()
    .enumerate()
    {
        let out = dir.path().join(format!("ds{i}"));
        let mut options = crate::bad_inputs::options(vec![grifdata_testdata::path(source)], &out);
        options.image = ImageOptions {
            width: 64,
            height: 64,
            jpeg,
            ..ImageOptions::default()
        };
        let report = grifdata_ingest::ingest(&options, &grifdata_ingest::Silent).unwrap();
        assert!(report.problems.is_empty(), "{:?}", report.problems);
        let frames = crate::bad_inputs::stored_frames(&out);
        assert!(frames.len() > 10, "{source}: {} frames", frames.len());
        for frame in frames {
            hasher.update(&(frame.len() as u64).to_le_bytes());
            hasher.update(&frame);
        }
    }
    hasher.finalize().to_hex().to_string()
}

#[test]
fn the_portable_codecs_store_the_same_bytes_on_every_build() {
    assert_eq!(
        portable_ingest(grifdata_ingest::JpegPath::Portable),
        PORTABLE_FRAMES_BLAKE3,
        "the portable frame path's bytes changed; if that is meant, update the constant and remake the demo's table in the README"
    );
    if Decoder::turbo_available() && Decoder::active() == Decoder::Turbo {
        // The fastest path on this build is libjpeg-turbo's, whose bytes differ: the check
        // above is not vacuous.
        assert_ne!(
            portable_ingest(grifdata_ingest::JpegPath::Fastest),
            PORTABLE_FRAMES_BLAKE3
        );
    }
}
