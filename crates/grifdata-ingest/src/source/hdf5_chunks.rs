//! Rows of a chunked, gzip-compressed `uint8` HDF5 array, inflated on the frame workers.
//!
//! `hdf5-pure` reads a window of rows on the calling thread: every chunk is read, inflated
//! and placed in turn, so the one source-reader thread did all of an image array's inflating
//! while the frame workers waited (`bench/results/2026-12-24-hdf5-ingest.md`: about one core
//! busy of two). Here the reader thread reads the window's stored chunks (cheap, sequential
//! I/O), the worker pool inflates them in parallel, and the reader places each chunk's bytes
//! into the window. This serves every chunk shape h5py writes: ALOHA's one frame a chunk and
//! h5py's own guess for robomimic and LIBERO (for example `(38, 32, 32, 1)`: many steps, part
//! of a frame, one channel).
//!
//! Only the pipelines that image arrays use are decoded here: deflate (gzip), with or without
//! shuffle, as `compression="gzip"` writes them, and no filter at all (ALOHA's raw chunks,
//! placed without the library's copy). Any other array (other filters, fletcher32,
//! chunks never written, a chunk index the library cannot list) answers `None` from
//! [`ChunkedRows::new`], and the caller reads it with the library, so nothing is lost, only
//! the speed-up.

use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use rayon::prelude::*;

/// HDF5's filter identifiers (H5Zpublic.h).
const FILTER_DEFLATE: u16 = 1;
const FILTER_SHUFFLE: u16 = 2;

/// A `uint8` array's chunks, listed once, for reading windows of rows.
pub(super) struct ChunkedRows {
    file: std::fs::File,
    shape: Vec<u64>,
    chunk: Vec<u64>,
    /// Every chunk, in the order of its first row.
    chunks: Vec<hdf5_pure::Chunk>,
    /// Whether each pipeline position is deflate (else shuffle), in application order.
    deflate: Vec<bool>,
}

impl ChunkedRows {
    /// The array's chunks, or `None` when this is not an array this path decodes (the
    /// library then reads it). `Err` only for a file that cannot be opened.
    pub(super) fn new(path: &Path, ds: &hdf5_pure::Dataset) -> std::io::Result<Option<Self>> {
        if !matches!(ds.dtype(), Ok(hdf5_pure::DType::U8)) || !ds.is_chunked() {
            return Ok(None);
        }
        let (Ok(shape), Ok(Some(chunk))) = (ds.shape(), ds.chunk_shape()) else {
            return Ok(None);
        };
        if shape.is_empty() || chunk.len() != shape.len() || chunk.contains(&0) {
            return Ok(None);
        }
        let pipeline = ds.filter_pipeline();
        if pipeline
            .iter()
            .any(|f| f.id != FILTER_DEFLATE && f.id != FILTER_SHUFFLE)
        {
            return Ok(None);
        }
        let Ok(mut chunks) = ds.chunks() else {
            return Ok(None);
        };
        // Chunks never written read as the fill value: the library knows it, this path not.
        let expected: u64 = shape
            .iter()
            .zip(&chunk)
            .map(|(s, c)| s.div_ceil(*c))
            .product();
        if chunks.len() as u64 != expected || chunks.iter().any(|c| c.offset.len() != shape.len()) {
            return Ok(None);
        }
        chunks.sort_by(|a, b| a.offset.cmp(&b.offset));
        Ok(Some(Self {
            file: std::fs::File::open(path)?,
            shape,
            chunk,
            chunks,
            deflate: pipeline.iter().map(|f| f.id == FILTER_DEFLATE).collect(),
        }))
    }

    /// Rows `start..start + count` (clipped to the array), row-major, the chunks inflated on
    /// `pool`. An error names the chunk by its offset.
    pub(super) fn read(
        &mut self,
        start: u64,
        count: u64,
        pool: &rayon::ThreadPool,
    ) -> Result<Vec<u8>, String> {
        let end = (start + count).min(self.shape[0]);
        let row: u64 = self.shape[1..].iter().product();
        let chunk_bytes: u64 = self.chunk.iter().product();
        let wanted: Vec<&hdf5_pure::Chunk> = self
            .chunks
            .iter()
            .filter(|c| c.offset[0] < end && c.offset[0] + self.chunk[0] > start)
            .collect();
        // The stored bytes, read in order on this thread.
        let mut stored = Vec::with_capacity(wanted.len());
        for c in &wanted {
            let mut bytes = vec![0u8; usize::try_from(c.storage_size).map_err(|e| e.to_string())?];
            self.file
                .seek(SeekFrom::Start(c.address))
                .and_then(|_| self.file.read_exact(&mut bytes))
                .map_err(|e| {
                    format!(
                        "chunk at {:?} ({} bytes at byte {}): {e}",
                        c.offset, c.storage_size, c.address
                    )
                })?;
            stored.push(bytes);
        }
        let deflate = &self.deflate;
        let decoded: Vec<Result<Vec<u8>, String>> = pool.install(|| {
            stored
                .into_par_iter()
                .zip(wanted.par_iter())
                .map(|(bytes, c)| {
                    decode(bytes, deflate, c.filter_mask, chunk_bytes)
                        .map_err(|e| format!("chunk at {:?}: {e}", c.offset))
                })
                .collect()
        });
        let mut out = vec![
            0u8;
            usize::try_from((end.saturating_sub(start)) * row)
                .map_err(|e| e.to_string())?
        ];
        for (c, data) in wanted.iter().zip(decoded) {
            place(
                &data?,
                &c.offset,
                &self.chunk,
                &self.shape,
                start,
                end,
                &mut out,
            );
        }
        Ok(out)
    }
}

/// Undoes a chunk's filters (in reverse order, skipping those its mask marks as not applied)
/// and checks its decoded size.
fn decode(stored: Vec<u8>, deflate: &[bool], mask: u32, expected: u64) -> Result<Vec<u8>, String> {
    let expected = usize::try_from(expected).map_err(|e| e.to_string())?;
    let mut data = stored;
    for (i, &is_deflate) in deflate.iter().enumerate().rev() {
        if i < 32 && (mask >> i) & 1 == 1 {
            continue;
        }
        // Shuffle over one-byte elements leaves the bytes as they are.
        if is_deflate {
            let mut out = Vec::with_capacity(expected);
            let mut z = flate2::Decompress::new(true);
            match z.decompress_vec(&data, &mut out, flate2::FlushDecompress::Finish) {
                Ok(flate2::Status::StreamEnd) => {}
                Ok(_) => {
                    return Err(format!(
                        "the gzip stream does not end where the chunk's {expected} bytes do (cut short, or longer)"
                    ));
                }
                Err(e) => return Err(format!("gzip: {e}")),
            }
            data = out;
        }
    }
    if data.len() != expected {
        return Err(format!(
            "decodes to {} bytes, expected {expected}",
            data.len()
        ));
    }
    Ok(data)
}

/// Copies the part of a decoded chunk inside rows `start..end` into `out` (those rows,
/// row-major). Trailing axes that the chunk spans whole are copied as one run.
fn place(
    data: &[u8],
    offset: &[u64],
    chunk: &[u64],
    shape: &[u64],
    start: u64,
    end: u64,
    out: &mut [u8],
) {
    let n = shape.len();
    // Per axis: the first and one-past-last index inside both the chunk and the window.
    let lo: Vec<u64> = (0..n)
        .map(|i| {
            if i == 0 {
                offset[0].max(start)
            } else {
                offset[i]
            }
        })
        .collect();
    let hi: Vec<u64> = (0..n)
        .map(|i| {
            let limit = if i == 0 { end } else { shape[i] };
            (offset[i] + chunk[i]).min(limit)
        })
        .collect();
    if (0..n).any(|i| lo[i] >= hi[i]) {
        return;
    }
    // Strides (in bytes) of the chunk and of the window.
    let mut cstride = vec![1u64; n];
    let mut wstride = vec![1u64; n];
    for i in (0..n - 1).rev() {
        cstride[i] = cstride[i + 1] * chunk[i + 1];
        wstride[i] = wstride[i + 1] * shape[i + 1];
    }
    // The outermost axis from which on the chunk covers every axis whole: one run from there.
    let mut k = n - 1;
    while k > 0 && offset[k] == 0 && chunk[k] == shape[k] {
        k -= 1;
    }
    let run = ((hi[k] - lo[k]) * cstride[k]) as usize;
    // An odometer over the axes before k.
    let mut idx: Vec<u64> = lo[..k].to_vec();
    loop {
        let mut src = (lo[k] - offset[k]) * cstride[k];
        let mut dst = if k == 0 {
            (lo[0] - start) * wstride[0]
        } else {
            lo[k] * wstride[k]
        };
        for (i, &v) in idx.iter().enumerate() {
            src += (v - offset[i]) * cstride[i];
            dst += if i == 0 {
                (v - start) * wstride[0]
            } else {
                v * wstride[i]
            };
        }
        let (src, dst) = (src as usize, dst as usize);
        out[dst..dst + run].copy_from_slice(&data[src..src + run]);
        // Next index tuple.
        let mut axis = k;
        loop {
            if axis == 0 {
                return;
            }
            axis -= 1;
            idx[axis] += 1;
            if idx[axis] < hi[axis] {
                break;
            }
            idx[axis] = lo[axis];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Places every chunk of a `shape` array cut into `chunk`s, each filled from the
    /// array's own row-major values, and checks the window against the array.
    fn check(shape: &[u64], chunk: &[u64], start: u64, count: u64) {
        let value = |ix: &[u64]| -> u8 {
            let mut v = 0u64;
            for (i, x) in ix.iter().enumerate() {
                v = v * 7 + x * (i as u64 + 3);
            }
            (v % 251) as u8
        };
        let n = shape.len();
        let end = (start + count).min(shape[0]);
        let row: u64 = shape[1..].iter().product();
        let mut out = vec![0u8; ((end - start) * row) as usize];
        let grid: Vec<u64> = shape
            .iter()
            .zip(chunk)
            .map(|(s, c)| s.div_ceil(*c))
            .collect();
        let mut g = vec![0u64; n];
        loop {
            let offset: Vec<u64> = g.iter().zip(chunk).map(|(a, c)| a * c).collect();
            // The chunk's bytes at full chunk size, past-the-edge elements as 0.
            let size: u64 = chunk.iter().product();
            let mut data = vec![0u8; size as usize];
            for (flat, byte) in data.iter_mut().enumerate() {
                let mut rest = flat as u64;
                let mut ix = vec![0u64; n];
                for i in (0..n).rev() {
                    ix[i] = offset[i] + rest % chunk[i];
                    rest /= chunk[i];
                }
                if ix.iter().zip(shape).all(|(x, s)| x < s) {
                    *byte = value(&ix);
                }
            }
            place(&data, &offset, chunk, shape, start, end, &mut out);
            let mut axis = n;
            loop {
                if axis == 0 {
                    break;
                }
                axis -= 1;
                g[axis] += 1;
                if g[axis] < grid[axis] {
                    break;
                }
                g[axis] = 0;
            }
            if g.iter().all(|x| *x == 0) {
                break;
            }
        }
        for (flat, byte) in out.iter().enumerate() {
            let mut rest = flat as u64;
            let mut ix = vec![0u64; n];
            for i in (1..n).rev() {
                ix[i] = rest % shape[i];
                rest /= shape[i];
            }
            ix[0] = start + rest;
            assert_eq!(
                *byte,
                value(&ix),
                "shape {shape:?} chunk {chunk:?} at {ix:?}"
            );
        }
    }

    #[test]
    fn windows_of_every_chunk_shape_come_out_row_major() {
        // One frame a chunk (ALOHA), h5py's guess for a LIBERO camera (edge chunks cut),
        // chunks of several whole frames, and a window that starts inside a chunk.
        check(&[6, 5, 4, 3], &[1, 5, 4, 3], 0, 6);
        check(&[13, 10, 9, 3], &[4, 4, 4, 1], 0, 8);
        check(&[13, 10, 9, 3], &[4, 4, 4, 1], 8, 8);
        check(&[13, 10, 9, 3], &[5, 10, 9, 3], 0, 13);
        check(&[13, 10, 9, 3], &[4, 3, 9, 3], 2, 5);
        check(&[9, 40], &[2, 16], 0, 9);
        check(&[7], &[3], 1, 4);
    }

    #[test]
    fn a_chunk_that_decodes_to_the_wrong_size_is_named() {
        use std::io::Write;
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
        z.write_all(&[1u8; 10]).unwrap();
        let stored = z.finish().unwrap();
        assert_eq!(
            decode(stored.clone(), &[true], 0, 10).unwrap(),
            vec![1u8; 10]
        );
        let err = decode(stored.clone(), &[true], 0, 12).unwrap_err();
        assert!(err.contains("expected 12"), "{err}");
        // A mask bit skips the filter: the stored bytes are the chunk.
        assert_eq!(decode(vec![5u8; 4], &[true], 1, 4).unwrap(), vec![5u8; 4]);
        let cut = decode(stored[..stored.len() / 2].to_vec(), &[true], 0, 10).unwrap_err();
        assert!(
            cut.contains("gzip") || cut.contains("does not end"),
            "{cut}"
        );
    }
}
