//! Trajectories and their segmentation (`docs/model.md`).

use crate::error::KernelError;
use crate::lfm_error::LfmError;

/// A trajectory: `T` equally spaced frames of `D` outputs, stored row-major (frame `t`,
/// output `d` at index `t·D + d`).
///
/// # Segments
/// With segment length `S`, segment `n` covers frames `n(S−1) … n(S−1)+S−1`: consecutive
/// segments share one frame, and a trajectory has `⌊(T−1)/(S−1)⌋` segments (trailing frames are
/// dropped). Its *residual* is the segment minus its own first frame, in the time-major
/// interleaved layout (`r[i·D + d] = y[n(S−1)+i][d] − y[n(S−1)][d]`).
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    n_outputs: usize,
    data: Vec<f64>,
}

impl Trajectory {
    /// A trajectory of `data.len() / n_outputs` frames.
    ///
    /// # Errors
    /// [`KernelError::Empty`] for zero outputs, [`KernelError::ShapeMismatch`] when the length is
    /// not a multiple of `n_outputs`, [`KernelError::NonFinite`] for NaN or infinite values
    /// (the index is the flat index `t·D + d`).
    pub fn new(n_outputs: usize, data: Vec<f64>) -> Result<Self, LfmError> {
        if n_outputs == 0 {
            return Err(KernelError::Empty { name: "outputs" }.into());
        }
        if !data.len().is_multiple_of(n_outputs) {
            return Err(KernelError::ShapeMismatch {
                name: "trajectory data",
                expected: (data.len() / n_outputs + 1) * n_outputs,
                found: data.len(),
            }
            .into());
        }
        crate::params::check_finite("trajectory", &data)?;
        Ok(Self { n_outputs, data })
    }

    /// A trajectory from one row of `D` values per frame.
    ///
    /// # Errors
    /// As [`Trajectory::new`]; [`KernelError::ShapeMismatch`] for ragged rows.
    pub fn from_rows<R: AsRef<[f64]>>(rows: &[R]) -> Result<Self, LfmError> {
        let d = rows.first().map_or(0, |r| r.as_ref().len());
        let mut data = Vec::with_capacity(rows.len() * d);
        for r in rows {
            let r = r.as_ref();
            if r.len() != d {
                return Err(KernelError::ShapeMismatch {
                    name: "trajectory row",
                    expected: d,
                    found: r.len(),
                }
                .into());
            }
            data.extend_from_slice(r);
        }
        Self::new(d, data)
    }

    /// Number of frames `T`.
    pub fn n_frames(&self) -> usize {
        self.data.len() / self.n_outputs
    }

    /// Number of outputs `D`.
    pub fn n_outputs(&self) -> usize {
        self.n_outputs
    }

    /// Frame `t` (`D` values).
    ///
    /// # Panics
    /// If `t` is out of range.
    pub fn frame(&self, t: usize) -> &[f64] {
        &self.data[t * self.n_outputs..(t + 1) * self.n_outputs]
    }

    /// All values, row-major (`T × D`).
    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }

    /// The same trajectory with every value multiplied by `factor`.
    pub fn scaled(&self, factor: f64) -> Self {
        Self {
            n_outputs: self.n_outputs,
            data: self.data.iter().map(|v| v * factor).collect(),
        }
    }

    /// Number of segments of length `segment_len` (`⌊(T−1)/(S−1)⌋`, or 0 when `T < S`).
    pub fn n_segments(&self, segment_len: usize) -> usize {
        let t = self.n_frames();
        if segment_len < 2 || t < segment_len {
            0
        } else {
            (t - 1) / (segment_len - 1)
        }
    }

    /// First frame of segment `n`.
    pub fn segment_start(n: usize, segment_len: usize) -> usize {
        n * (segment_len - 1)
    }

    /// The residuals of all segments as the columns of an `(S·D) × N` matrix.
    pub fn residuals(&self, segment_len: usize) -> faer::Mat<f64> {
        let (d, s) = (self.n_outputs, segment_len);
        let n = self.n_segments(s);
        faer::Mat::from_fn(s * d, n, |row, seg| {
            let (i, o) = (row / d, row % d);
            let start = Self::segment_start(seg, s);
            self.data[(start + i) * d + o] - self.data[start * d + o]
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_share_one_frame_and_trailing_frames_drop() {
        let rows: Vec<Vec<f64>> = (0..45).map(|t| vec![t as f64, -(t as f64)]).collect();
        let tr = Trajectory::from_rows(&rows).unwrap();
        assert_eq!(tr.n_segments(20), 2); // frames 0–19, 19–38; 39–44 dropped
        let r = tr.residuals(20);
        assert_eq!((r.nrows(), r.ncols()), (40, 2));
        // segment 1 starts at frame 19: residual at its last sample = 38 − 19
        assert_eq!(r[(19 * 2, 1)], 19.0);
        assert_eq!(r[(19 * 2 + 1, 1)], -19.0);
        assert_eq!(r[(0, 1)], 0.0);
        assert_eq!(
            Trajectory::from_rows(&rows[..19]).unwrap().n_segments(20),
            0
        );
    }

    #[test]
    fn bad_trajectories_are_rejected() {
        assert!(Trajectory::new(2, vec![1.0, 2.0, 3.0]).is_err());
        assert!(Trajectory::new(1, vec![f64::NAN]).is_err());
        assert!(Trajectory::from_rows(&[vec![1.0, 2.0], vec![1.0]]).is_err());
    }
}
