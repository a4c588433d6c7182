//! The two JPEG decoders (libjpeg-turbo, pure Rust) give the same frames, within a bound.

use grifdata_ingest::ImageOptions;
use grifdata_ingest::frame::{FrameInput, decode_with, pixels, process_with};
use grifdata_ingest::jpeg::Decoder;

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
