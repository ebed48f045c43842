//! Middlebury optical flow (`.flo`): the float32 tag 202021.25, int32 width, int32 height, then
//! width * height (u, v) float32 pairs, row-major, all little-endian.
//!
//! Unknown flow: a component with magnitude above 1e9 (Middlebury's `UNKNOWN_FLOW_THRESH`)
//! marks the pixel unknown. Such pixels, and any non-finite component, are read as NaN in BOTH
//! u and v; [`FlowField::is_known`] tests a pixel. On writing, a pixel with a NaN or infinite
//! component is written as (1e10, 1e10), Middlebury's `UNKNOWN_FLOW`.

use std::path::Path;

use super::{IoError, memory, read_all, write_all};

/// The magic number opening every `.flo` file.
pub const FLO_TAG: f32 = 202_021.25;
/// Components with a magnitude above this mean "unknown".
pub const UNKNOWN_THRESHOLD: f32 = 1e9;
/// What an unknown component is written as.
pub const UNKNOWN_VALUE: f32 = 1e10;
/// Largest width or height accepted (the Middlebury reference code's own limit).
pub const MAX_SIDE: usize = 99_999;

const HEADER_BYTES: usize = 12;

/// A dense flow field, pixels per frame, row-major. Unknown pixels are NaN in both components.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowField {
    pub width: usize,
    pub height: usize,
    /// Horizontal flow (to the right), width * height values.
    pub u: Vec<f32>,
    /// Vertical flow (downwards), width * height values.
    pub v: Vec<f32>,
}

impl FlowField {
    /// Whether pixel `index` (row-major) has known flow.
    pub fn is_known(&self, index: usize) -> bool {
        matches!(
            (self.u.get(index), self.v.get(index)),
            (Some(u), Some(v)) if u.is_finite() && v.is_finite()
        )
    }

    /// Number of pixels with known flow.
    pub fn known_count(&self) -> usize {
        (0..self.u.len()).filter(|&i| self.is_known(i)).count()
    }
}

/// Reads a `.flo` file.
pub fn read_flo(path: &Path) -> Result<FlowField, IoError> {
    let bytes = read_all(path)?;
    read_flo_from_bytes(&bytes).map_err(|e| e.at(path))
}

/// Writes a `.flo` file.
pub fn write_flo(path: &Path, flow: &FlowField) -> Result<(), IoError> {
    let bytes = write_flo_to_bytes(flow).map_err(|e| e.at(path))?;
    write_all(path, &bytes)
}

fn flo_error(reason: String) -> IoError {
    IoError::Flo {
        path: memory(),
        reason,
    }
}

fn le_bytes(bytes: &[u8], at: usize) -> Option<[u8; 4]> {
    bytes.get(at..at + 4)?.try_into().ok()
}

/// Parses the bytes of a `.flo` file.
pub fn read_flo_from_bytes(bytes: &[u8]) -> Result<FlowField, IoError> {
    let (Some(tag), Some(w), Some(h)) =
        (le_bytes(bytes, 0), le_bytes(bytes, 4), le_bytes(bytes, 8))
    else {
        return Err(flo_error(format!(
            "truncated header: {} bytes, a .flo header is {HEADER_BYTES}",
            bytes.len()
        )));
    };
    let tag = f32::from_le_bytes(tag);
    if tag != FLO_TAG {
        return Err(flo_error(format!(
            "wrong tag {tag} (bytes {:02x?}), expected {FLO_TAG}: not a .flo file or wrong byte order",
            bytes.get(..4).unwrap_or_default()
        )));
    }
    let (w, h) = (i32::from_le_bytes(w), i32::from_le_bytes(h));
    let (width, height) = match (usize::try_from(w), usize::try_from(h)) {
        (Ok(width), Ok(height))
            if (1..=MAX_SIDE).contains(&width) && (1..=MAX_SIDE).contains(&height) =>
        {
            (width, height)
        }
        _ => {
            return Err(flo_error(format!(
                "bad size {w} x {h} (width x height): each must be in 1..={MAX_SIDE}"
            )));
        }
    };
    // Checked: the sides are bounded, but width * height * 8 exceeds a 32-bit usize.
    let Some((pixels, expected)) = width
        .checked_mul(height)
        .and_then(|p| Some((p, p.checked_mul(8)?.checked_add(HEADER_BYTES)?)))
    else {
        return Err(flo_error(format!("size {width} x {height} is too large")));
    };
    if bytes.len() != expected {
        return Err(flo_error(format!(
            "{width} x {height} flow needs {expected} bytes, file has {}{}",
            bytes.len(),
            if bytes.len() < expected {
                " (truncated)"
            } else {
                " (trailing bytes)"
            }
        )));
    }
    let data = bytes.get(HEADER_BYTES..).unwrap_or_default();
    let mut u = Vec::with_capacity(pixels);
    let mut v = Vec::with_capacity(pixels);
    for pair in data.chunks_exact(8) {
        let (Some(a), Some(b)) = (le_bytes(pair, 0), le_bytes(pair, 4)) else {
            return Err(flo_error("internal: short pair".to_owned()));
        };
        let (pu, pv) = (f32::from_le_bytes(a), f32::from_le_bytes(b));
        let known = pu.is_finite()
            && pv.is_finite()
            && pu.abs() <= UNKNOWN_THRESHOLD
            && pv.abs() <= UNKNOWN_THRESHOLD;
        if known {
            u.push(pu);
            v.push(pv);
        } else {
            u.push(f32::NAN);
            v.push(f32::NAN);
        }
    }
    Ok(FlowField {
        width,
        height,
        u,
        v,
    })
}

/// Encodes a flow field as `.flo` bytes; NaN or infinite pixels become the unknown marker.
pub fn write_flo_to_bytes(flow: &FlowField) -> Result<Vec<u8>, IoError> {
    let FlowField {
        width,
        height,
        u,
        v,
    } = flow;
    if !(1..=MAX_SIDE).contains(width) || !(1..=MAX_SIDE).contains(height) {
        return Err(flo_error(format!(
            "bad size {width} x {height} (width x height): each must be in 1..={MAX_SIDE}"
        )));
    }
    let pixels = width.saturating_mul(*height);
    for (name, comp) in [("u", u), ("v", v)] {
        if comp.len() != pixels {
            return Err(flo_error(format!(
                "component {name} has {} values, expected width * height = {pixels}",
                comp.len()
            )));
        }
    }
    let (Ok(w), Ok(h)) = (i32::try_from(*width), i32::try_from(*height)) else {
        return Err(flo_error(format!(
            "size {width} x {height} does not fit int32"
        )));
    };
    let mut bytes = Vec::with_capacity(pixels.saturating_mul(8).saturating_add(HEADER_BYTES));
    bytes.extend_from_slice(&FLO_TAG.to_le_bytes());
    bytes.extend_from_slice(&w.to_le_bytes());
    bytes.extend_from_slice(&h.to_le_bytes());
    for (&pu, &pv) in u.iter().zip(v) {
        let (pu, pv) = if pu.is_finite() && pv.is_finite() {
            (pu, pv)
        } else {
            (UNKNOWN_VALUE, UNKNOWN_VALUE)
        };
        bytes.extend_from_slice(&pu.to_le_bytes());
        bytes.extend_from_slice(&pv.to_le_bytes());
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::{png::read_png, testdata};

    fn sample() -> FlowField {
        let (width, height) = (5, 3);
        let mut u: Vec<f32> = (0..15).map(|i| i as f32 * 0.25 - 1.0).collect();
        let mut v: Vec<f32> = (0..15).map(|i| 2.0 - i as f32 * 0.125).collect();
        u[4] = f32::NAN;
        v[4] = f32::NAN;
        u[7] = f32::INFINITY; // a bad component makes the whole pixel unknown
        FlowField {
            width,
            height,
            u,
            v,
        }
    }

    #[test]
    fn round_trip_keeps_values_and_unknowns() {
        let flow = sample();
        let bytes = write_flo_to_bytes(&flow).unwrap();
        assert_eq!(bytes.len(), 12 + 15 * 8);
        // unknown pixels are written as Middlebury's marker
        let at = 12 + 4 * 8;
        assert_eq!(bytes[at..at + 4], UNKNOWN_VALUE.to_le_bytes());
        let back = read_flo_from_bytes(&bytes).unwrap();
        assert_eq!((back.width, back.height), (5, 3));
        for i in 0..15 {
            if i == 4 || i == 7 {
                assert!(!back.is_known(i), "pixel {i} should be unknown");
                assert!(back.u[i].is_nan() && back.v[i].is_nan());
            } else {
                assert!(back.is_known(i));
                assert_eq!(back.u[i], flow.u[i]);
                assert_eq!(back.v[i], flow.v[i]);
            }
        }
        assert_eq!(back.known_count(), 13);
    }

    #[test]
    fn file_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.flo");
        write_flo(&path, &sample()).unwrap();
        let back = read_flo(&path).unwrap();
        assert_eq!(back.known_count(), 13);
        assert_eq!(back.u[0], -1.0);
    }

    #[test]
    fn components_above_threshold_are_unknown() {
        let mut bytes = write_flo_to_bytes(&sample()).unwrap();
        // pixel 1: u = 1.5e9 (unknown), v unchanged
        bytes[12 + 8..12 + 12].copy_from_slice(&1.5e9f32.to_le_bytes());
        let back = read_flo_from_bytes(&bytes).unwrap();
        assert!(!back.is_known(1));
        assert!(back.v[1].is_nan());
        assert!(back.is_known(2));
    }

    #[test]
    fn corrupt_files_are_errors() {
        let good = write_flo_to_bytes(&sample()).unwrap();
        let msg = |b: &[u8]| read_flo_from_bytes(b).unwrap_err().to_string();

        assert!(msg(&good[..7]).contains("truncated header"));
        assert!(msg(&[]).contains("truncated header"));
        assert!(msg(&good[..good.len() - 1]).contains("truncated"));
        let mut long = good.clone();
        long.push(0);
        assert!(msg(&long).contains("trailing"));

        let mut wrong_tag = good.clone();
        wrong_tag[..4].copy_from_slice(&1.0f32.to_le_bytes());
        assert!(msg(&wrong_tag).contains("wrong tag"));

        let mut negative = good.clone();
        negative[4..8].copy_from_slice(&(-5i32).to_le_bytes());
        assert!(msg(&negative).contains("bad size -5 x 3"));

        // absurd size: rejected before any allocation
        let mut huge = good.clone();
        huge[4..8].copy_from_slice(&i32::MAX.to_le_bytes());
        huge[8..12].copy_from_slice(&i32::MAX.to_le_bytes());
        assert!(msg(&huge).contains("bad size"));
        let mut big = good;
        big[4..8].copy_from_slice(&90_000i32.to_le_bytes());
        big[8..12].copy_from_slice(&90_000i32.to_le_bytes());
        assert!(msg(&big).contains("truncated"));

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.flo");
        std::fs::write(&path, &wrong_tag).unwrap();
        let err = read_flo(&path).unwrap_err();
        assert_eq!(err.path(), path.as_path(), "error names the file: {err}");
        assert!(err.to_string().contains("bad.flo"));
        assert!(read_flo(&dir.path().join("missing.flo")).is_err());
    }

    #[test]
    fn random_corruption_never_panics() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let good = write_flo_to_bytes(&sample()).unwrap();
        for _ in 0..500 {
            let mut bad = good.clone();
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..bad.len());
                bad[i] = rng.random();
            }
            if rng.random_bool(0.3) {
                bad.truncate(rng.random_range(0..bad.len()));
            }
            if let Ok(f) = read_flo_from_bytes(&bad) {
                assert_eq!(f.u.len(), f.width * f.height);
            }
        }
    }

    #[test]
    fn writer_rejects_inconsistent_fields() {
        let mut flow = sample();
        flow.v.pop();
        let err = write_flo_to_bytes(&flow).unwrap_err().to_string();
        assert!(err.contains("component v has 14 values"), "{err}");
        flow.width = 0;
        assert!(write_flo_to_bytes(&flow).is_err());
    }

    #[test]
    fn reads_real_middlebury_ground_truth() {
        let Some(root) = testdata("reads_real_middlebury_ground_truth") else {
            return;
        };
        let seq = root.join("flow/middlebury/RubberWhale");
        let flow = read_flo(&seq.join("flow10.flo")).unwrap();
        let frame = read_png(&seq.join("frame10.png")).unwrap();
        assert_eq!((flow.width, flow.height), (frame.width, frame.height));
        assert_eq!((flow.width, flow.height), (584, 388));
        let known = flow.known_count();
        assert!(
            known > 0 && known < flow.width * flow.height,
            "known {known}"
        );
        // RubberWhale's motion is small: every known vector is within a few pixels
        let max = (0..flow.u.len())
            .filter(|&i| flow.is_known(i))
            .map(|i| flow.u[i].hypot(flow.v[i]))
            .fold(0.0f32, f32::max);
        assert!(max > 0.1 && max < 20.0, "max |flow| {max}");
    }
}
