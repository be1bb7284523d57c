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
///
/// # Missing values
/// A value may be missing, stored as `NaN` (`docs/model.md`, *Missing values*): densities use
/// the Gaussian marginal of what is observed and EM its expected statistics. Infinite values
/// are errors.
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
    /// not a multiple of `n_outputs`, [`KernelError::NonFinite`] for an infinite value (the
    /// index is the flat index `t·D + d`). `NaN` is a missing value.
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
        if let Some(index) = data.iter().position(|v| v.is_infinite()) {
            return Err(KernelError::NonFinite {
                name: "trajectory",
                index,
                value: data[index],
            }
            .into());
        }
        Ok(Self { n_outputs, data })
    }

    /// Number of missing values (`NaN`).
    pub fn n_missing(&self) -> usize {
        self.data.iter().filter(|v| v.is_nan()).count()
    }

    /// Whether segment `n` of length `segment_len` has a missing value.
    ///
    /// # Panics
    /// If the segment is out of range.
    pub fn segment_has_missing(&self, n: usize, segment_len: usize) -> bool {
        let d = self.n_outputs;
        let start = Self::segment_start(n, segment_len) * d;
        self.data[start..start + segment_len * d]
            .iter()
            .any(|v| v.is_nan())
    }

    /// The same trajectory with every missing value filled in: linearly between the nearest
    /// observed values of its output, the nearest one before the first or after the last, and
    /// 0 for an output never observed. For initialisation heuristics only.
    pub fn filled(&self) -> Self {
        let d = self.n_outputs;
        let t = self.n_frames();
        let mut data = self.data.clone();
        for o in 0..d {
            let obs: Vec<usize> = (0..t).filter(|&f| !data[f * d + o].is_nan()).collect();
            if obs.is_empty() {
                for f in 0..t {
                    data[f * d + o] = 0.0;
                }
                continue;
            }
            let mut next = 0; // index into obs of the first observed frame ≥ f
            for f in 0..t {
                while next < obs.len() && obs[next] < f {
                    next += 1;
                }
                if !data[f * d + o].is_nan() {
                    continue;
                }
                data[f * d + o] = match (next.checked_sub(1).map(|i| obs[i]), obs.get(next)) {
                    (Some(a), Some(&b)) => {
                        let w = (f - a) as f64 / (b - a) as f64;
                        (1.0 - w) * self.data[a * d + o] + w * self.data[b * d + o]
                    }
                    (Some(a), None) => self.data[a * d + o],
                    (None, Some(&b)) => self.data[b * d + o],
                    (None, None) => 0.0,
                };
            }
        }
        Self { n_outputs: d, data }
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

    /// The residuals of all segments as the columns of an `(S·D) × N` matrix (`NaN` where a
    /// value or the segment's first value of its output is missing).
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
    fn filling_interpolates_between_observed_values() {
        let nan = f64::NAN;
        let tr =
            Trajectory::new(2, vec![nan, nan, 1.0, nan, nan, nan, 4.0, nan, nan, nan]).unwrap();
        assert_eq!(tr.n_missing(), 8);
        assert!(tr.segment_has_missing(1, 2));
        let f = tr.filled();
        assert_eq!(
            f.as_slice(),
            &[1.0, 0.0, 1.0, 0.0, 2.5, 0.0, 4.0, 0.0, 4.0, 0.0]
        );
        assert_eq!(f.n_missing(), 0);
    }

    #[test]
    fn bad_trajectories_are_rejected() {
        assert!(Trajectory::new(2, vec![1.0, 2.0, 3.0]).is_err());
        assert!(Trajectory::new(1, vec![f64::INFINITY]).is_err());
        assert!(Trajectory::new(1, vec![f64::NEG_INFINITY]).is_err());
        assert_eq!(Trajectory::new(1, vec![f64::NAN]).unwrap().n_missing(), 1);
        assert!(Trajectory::from_rows(&[vec![1.0, 2.0], vec![1.0]]).is_err());
    }
}
