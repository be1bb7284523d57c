//! Explicit-duration (hidden semi-Markov) inference over segmentations of one sequence.
//!
//! A sequence of `T` frames is cut into consecutive segments that share their boundary frame:
//! a segment of `d` frames starting at frame `b` covers `b … b + d − 1`, and the next one
//! starts at `b + d − 1`. The first segment starts at frame 0. Each segment has a state; the
//! first state is drawn from `π`, each next one from `A[previous]` (self-transitions are
//! allowed: two segments of one state in a row), and each segment's number of frames from its
//! state's duration distribution on `min … max` (`min ≥ 2`). The segments cover frames
//! `0 … E`, with `E` the last frame `≤ T − 1` that a segmentation of non-zero probability can
//! end on (`E = T − 1` whenever the durations allow it; with a single duration `S`, as in a
//! fixed-length model, `E = ⌊(T−1)/(S−1)⌋ (S−1)`, the trailing frames dropped).
//!
//! The inputs are
//! - `log_initial`: `log π`, length `K`;
//! - `log_transition`: `log A`, `K × K`, row = from-state;
//! - `log_duration`: `K × (max − min + 1)`, entry `(k, d − min)` = `log p_k(d)`;
//! - a [`SegmentTable`]: `log p(segment | state, the past)` for every start frame, state and
//!   duration (an autoregressive emission conditions on the frames before the segment).
//!
//! # Formula
//! With `in(b, k)` the log-probability that a segment of state `k` starts at frame `b`
//! (`log π_k` at `b = 0`, else `logsumexp_j α(b, j) + log A_jk`),
//!
//! ```text
//! α(e, k) = logsumexp_d [ log p_k(d) + log b(e − d + 1, d, k) + in(e − d + 1, k) ]
//! out(b, k) = logsumexp_d [ log p_k(d) + log b(b, d, k) + β(b + d − 1, k) ]
//! β(E, j) = 0,   β(e, j) = logsumexp_k [ log A_jk + out(e, k) ]
//! log p(Y) = logsumexp_k α(E, k)
//! p(segment b, d, k | Y) = exp(in(b, k) + log p_k(d) + log b(b, d, k) + β(b + d − 1, k) − log p(Y))
//! ```
//!
//! Every log-sum-exp is shifted by its own maximum, so no NaN arises from `−∞` entries. The
//! cost is `O(T K (max − min + 1) + T K²)` per sequence.

use crate::{HmmError, Operand, RowMatrix};

/// Log-densities of every possible segment of one sequence: `(start frame, frames, state)`
/// for `min ≤ frames ≤ max`, `start + frames ≤ n_frames`; `−∞` marks a segment that cannot
/// occur (and is the value of every entry of [`SegmentTable::new`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentTable {
    n_frames: usize,
    n_states: usize,
    min: usize,
    max: usize,
    values: Vec<f64>,
}

impl SegmentTable {
    /// A table of `−∞` for `n_frames` frames, `n_states` states and durations `min … max`.
    ///
    /// # Errors
    /// [`HmmError::NoStates`] for zero states, [`HmmError::InvalidSetting`] for `min < 2` or
    /// `max < min`.
    pub fn new(n_frames: usize, n_states: usize, min: usize, max: usize) -> Result<Self, HmmError> {
        if n_states == 0 {
            return Err(HmmError::NoStates);
        }
        if min < 2 || max < min {
            return Err(HmmError::InvalidSetting {
                setting: crate::Setting::Durations,
                value: if min < 2 { min as f64 } else { max as f64 },
            });
        }
        Ok(Self {
            n_frames,
            n_states,
            min,
            max,
            values: vec![f64::NEG_INFINITY; n_frames * n_states * (max - min + 1)],
        })
    }

    /// A table whose entry `(b, d, k)` is `f(b, d, k)` wherever the segment fits.
    ///
    /// # Errors
    /// As [`SegmentTable::new`].
    pub fn from_fn(
        n_frames: usize,
        n_states: usize,
        min: usize,
        max: usize,
        mut f: impl FnMut(usize, usize, usize) -> f64,
    ) -> Result<Self, HmmError> {
        let mut t = Self::new(n_frames, n_states, min, max)?;
        for b in 0..n_frames {
            for d in min..=max.min(n_frames - b) {
                for k in 0..n_states {
                    t.set(b, d, k, f(b, d, k));
                }
            }
        }
        Ok(t)
    }

    fn index(&self, b: usize, d: usize, k: usize) -> usize {
        (b * self.n_states + k) * (self.max - self.min + 1) + (d - self.min)
    }

    /// Number of frames `T`.
    pub fn n_frames(&self) -> usize {
        self.n_frames
    }

    /// Number of states `K`.
    pub fn n_states(&self) -> usize {
        self.n_states
    }

    /// The shortest duration (frames).
    pub fn min(&self) -> usize {
        self.min
    }

    /// The longest duration (frames).
    pub fn max(&self) -> usize {
        self.max
    }

    /// Entry `(b, d, k)`; `−∞` for a segment that does not fit.
    pub fn get(&self, b: usize, d: usize, k: usize) -> f64 {
        if d < self.min || d > self.max || b + d > self.n_frames || k >= self.n_states {
            return f64::NEG_INFINITY;
        }
        self.values[self.index(b, d, k)]
    }

    /// Sets entry `(b, d, k)`.
    ///
    /// # Panics
    /// If the segment does not fit (`d` outside `min … max`, `b + d > n_frames`) or `k` is out
    /// of range.
    pub fn set(&mut self, b: usize, d: usize, k: usize, value: f64) {
        assert!(
            (self.min..=self.max).contains(&d) && b + d <= self.n_frames && k < self.n_states,
            "segment ({b}, {d}, {k}) outside the table"
        );
        let i = self.index(b, d, k);
        self.values[i] = value;
    }
}

/// One segment of a segmentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// Its first frame.
    pub start: usize,
    /// Its number of frames (it ends at `start + frames − 1`, where the next one starts).
    pub frames: usize,
    /// Its state.
    pub state: usize,
}

/// Result of [`semi_viterbi`].
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct SemiPath {
    /// The most probable segmentation, in order.
    pub segments: Vec<Segment>,
    /// Its joint log-probability `log p(segments, Y)`.
    pub log_probability: f64,
}

/// Result of [`semi_forward_backward`].
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct SemiPosteriors {
    /// `log p(Y)`.
    pub log_likelihood: f64,
    /// The last frame the segmentations cover (`E`).
    pub end_frame: usize,
    /// `p(segment (b, d, k) | Y)` for every entry of the table (probabilities, not logs).
    pub segments: SegmentTable,
    /// `p(the first segment has state k | Y)`.
    pub initial: Vec<f64>,
    /// Expected number of transitions `j → k` (`K × K`, row = from-state).
    pub transitions: RowMatrix,
    /// Expected number of segments of state `k` with `d` frames (`K × (max − min + 1)`,
    /// column `d − min`).
    pub durations: RowMatrix,
    /// `p(a segment starts at frame t | Y)` for `t = 0 … E − 1` (1 at frame 0).
    pub boundaries: Vec<f64>,
}

fn lse(values: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = values.collect();
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Checks the operands against the table; returns `K`.
fn check(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_duration: &RowMatrix,
    table: &SegmentTable,
) -> Result<usize, HmmError> {
    let k = table.n_states;
    if log_initial.len() != k {
        return Err(HmmError::StateCountMismatch {
            operand: Operand::InitialProbabilities,
            expected: k,
            found: log_initial.len(),
        });
    }
    if log_transition.rows() != k || log_transition.cols() != k {
        return Err(HmmError::StateCountMismatch {
            operand: Operand::TransitionMatrix,
            expected: k,
            found: log_transition.rows(),
        });
    }
    if log_duration.rows() != k || log_duration.cols() != table.max - table.min + 1 {
        return Err(HmmError::StateCountMismatch {
            operand: Operand::Durations,
            expected: k,
            found: log_duration.rows(),
        });
    }
    for b in 0..table.n_frames {
        for d in table.min..=table.max.min(table.n_frames - b) {
            for s in 0..k {
                let v = table.get(b, d, s);
                if v.is_nan() || v == f64::INFINITY {
                    return Err(HmmError::NonFiniteLogLikelihood {
                        sequence: 0,
                        step: b,
                        state: s,
                        value: v,
                    });
                }
            }
        }
    }
    if table.n_frames < table.min {
        return Err(HmmError::EmptySequence { sequence: 0 });
    }
    Ok(k)
}

/// The forward pass: `α` (`T × K`, `−∞` where no segment ends) and `in` (`T × K`).
fn forward(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_duration: &RowMatrix,
    table: &SegmentTable,
) -> (RowMatrix, RowMatrix) {
    let (t, k) = (table.n_frames, table.n_states);
    let mut alpha = RowMatrix::filled(t, k, f64::NEG_INFINITY);
    let mut into = RowMatrix::filled(t, k, f64::NEG_INFINITY);
    into.row_mut(0).copy_from_slice(log_initial);
    for e in 1..t {
        // segments ending at e start at b = e − d + 1 ≥ 0; `in(b)` is final once α(b) is
        for s in 0..k {
            let v = lse((table.min..=table.max.min(e + 1)).map(|d| {
                let b = e + 1 - d;
                log_duration.row(s)[d - table.min] + table.get(b, d, s) + into.row(b)[s]
            }));
            alpha.row_mut(e)[s] = v;
        }
        if e + 1 < t {
            for s in 0..k {
                let v = lse((0..k).map(|j| alpha.row(e)[j] + log_transition.row(j)[s]));
                into.row_mut(e)[s] = v;
            }
        }
    }
    (alpha, into)
}

/// The last frame a segmentation of non-zero probability ends on.
fn end_frame(alpha: &RowMatrix) -> Result<usize, HmmError> {
    (0..alpha.rows())
        .rev()
        .find(|&e| alpha.row(e).iter().any(|v| *v > f64::NEG_INFINITY))
        .ok_or(HmmError::ImpossibleObservation {
            sequence: 0,
            step: 0,
        })
}

/// `log p(Y)` under the explicit-duration model (module documentation), and the last frame
/// the segmentations cover.
///
/// # Errors
/// Shape mismatches ([`HmmError::StateCountMismatch`]), NaN or `+∞` entries
/// ([`HmmError::NonFiniteLogLikelihood`]), a sequence shorter than the shortest segment
/// ([`HmmError::EmptySequence`]) or without any segmentation of non-zero probability
/// ([`HmmError::ImpossibleObservation`]).
pub fn semi_log_likelihood(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_duration: &RowMatrix,
    table: &SegmentTable,
) -> Result<(f64, usize), HmmError> {
    check(log_initial, log_transition, log_duration, table)?;
    let (alpha, _) = forward(log_initial, log_transition, log_duration, table);
    let e = end_frame(&alpha)?;
    Ok((lse(alpha.row(e).iter().copied()), e))
}

/// Posteriors of segments, first states, transitions, durations and boundaries (module
/// documentation).
///
/// # Errors
/// As [`semi_log_likelihood`].
pub fn semi_forward_backward(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_duration: &RowMatrix,
    table: &SegmentTable,
) -> Result<SemiPosteriors, HmmError> {
    let k = check(log_initial, log_transition, log_duration, table)?;
    let (alpha, into) = forward(log_initial, log_transition, log_duration, table);
    let end = end_frame(&alpha)?;
    let log_z = lse(alpha.row(end).iter().copied());
    let (min, max) = (table.min, table.max);
    // β(e, j) for e ≤ E and out(b, k) for b < E
    let mut beta = RowMatrix::filled(end + 1, k, f64::NEG_INFINITY);
    let mut out = RowMatrix::filled(end + 1, k, f64::NEG_INFINITY);
    beta.row_mut(end).fill(0.0);
    for b in (0..end).rev() {
        for s in 0..k {
            let v = lse((min..=max.min(end + 1 - b)).map(|d| {
                log_duration.row(s)[d - min] + table.get(b, d, s) + beta.row(b + d - 1)[s]
            }));
            out.row_mut(b)[s] = v;
        }
        if b > 0 {
            for j in 0..k {
                let v = lse((0..k).map(|s| log_transition.row(j)[s] + out.row(b)[s]));
                beta.row_mut(b)[j] = v;
            }
        }
    }
    let mut segments = SegmentTable::new(table.n_frames, k, min, max)?;
    segments.values.fill(0.0);
    let width = max - min + 1;
    let mut durations = RowMatrix::zeros(k, width);
    let mut boundaries = vec![0.0; end];
    for (b, boundary) in boundaries.iter_mut().enumerate() {
        for s in 0..k {
            for d in min..=max.min(end + 1 - b) {
                let lp = into.row(b)[s]
                    + log_duration.row(s)[d - min]
                    + table.get(b, d, s)
                    + beta.row(b + d - 1)[s]
                    - log_z;
                let p = if lp == f64::NEG_INFINITY {
                    0.0
                } else {
                    lp.exp()
                };
                segments.set(b, d, s, p);
                durations.row_mut(s)[d - min] += p;
                *boundary += p;
            }
        }
    }
    let initial: Vec<f64> = (0..k)
        .map(|s| (min..=max).map(|d| segments.get(0, d, s).max(0.0)).sum())
        .collect();
    let mut transitions = RowMatrix::zeros(k, k);
    for b in 1..end {
        for j in 0..k {
            for s in 0..k {
                let lp = alpha.row(b)[j] + log_transition.row(j)[s] + out.row(b)[s] - log_z;
                if lp > f64::NEG_INFINITY {
                    transitions.row_mut(j)[s] += lp.exp();
                }
            }
        }
    }
    Ok(SemiPosteriors {
        log_likelihood: log_z,
        end_frame: end,
        segments,
        initial,
        transitions,
        durations,
        boundaries,
    })
}

/// The most probable segmentation and its states (module documentation); ties go to the
/// smaller duration, then the smaller state.
///
/// # Errors
/// As [`semi_log_likelihood`].
pub fn semi_viterbi(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_duration: &RowMatrix,
    table: &SegmentTable,
) -> Result<SemiPath, HmmError> {
    let k = check(log_initial, log_transition, log_duration, table)?;
    let t = table.n_frames;
    let (min, max) = (table.min, table.max);
    let mut delta = RowMatrix::filled(t, k, f64::NEG_INFINITY);
    // the best way into a segment of state s starting at b: (value, previous state)
    let mut into: Vec<Vec<(f64, Option<usize>)>> = vec![vec![(f64::NEG_INFINITY, None); k]; t];
    for (s, v) in log_initial.iter().enumerate() {
        into[0][s] = (*v, None);
    }
    let mut best_d = vec![vec![0usize; k]; t];
    for e in 1..t {
        for s in 0..k {
            let (mut best, mut arg) = (f64::NEG_INFINITY, 0);
            for d in min..=max.min(e + 1) {
                let b = e + 1 - d;
                let v = log_duration.row(s)[d - min] + table.get(b, d, s) + into[b][s].0;
                if v > best {
                    (best, arg) = (v, d);
                }
            }
            delta.row_mut(e)[s] = best;
            best_d[e][s] = arg;
        }
        if e + 1 < t {
            for (s, slot) in into[e].iter_mut().enumerate() {
                let (mut best, mut arg) = (f64::NEG_INFINITY, None);
                for j in 0..k {
                    let v = delta.row(e)[j] + log_transition.row(j)[s];
                    if v > best {
                        (best, arg) = (v, Some(j));
                    }
                }
                *slot = (best, arg);
            }
        }
    }
    let end = end_frame(&delta)?;
    let (mut s, mut best) = (0, f64::NEG_INFINITY);
    for (j, &v) in delta.row(end).iter().enumerate() {
        if v > best {
            (s, best) = (j, v);
        }
    }
    let mut segments = Vec::new();
    let mut e = end;
    loop {
        let d = best_d[e][s];
        let b = e + 1 - d;
        segments.push(Segment {
            start: b,
            frames: d,
            state: s,
        });
        match into[b][s].1 {
            Some(j) if b > 0 => {
                s = j;
                e = b;
            }
            _ => break,
        }
    }
    segments.reverse();
    Ok(SemiPath {
        segments,
        log_probability: best,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator for test values.
    fn values(seed: u64, n: usize) -> Vec<f64> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 53) as f64
            })
            .collect()
    }

    fn normalised(v: &[f64]) -> Vec<f64> {
        let s: f64 = v.iter().sum();
        v.iter().map(|x| (x / s).ln()).collect()
    }

    struct Case {
        pi: Vec<f64>,
        a: RowMatrix,
        dur: RowMatrix,
        table: SegmentTable,
    }

    fn case(t: usize, k: usize, min: usize, max: usize, seed: u64) -> Case {
        let w = max - min + 1;
        let r = values(seed, k + k * k + k * w + t * k * w);
        let pi = normalised(&r[..k]);
        let mut a = RowMatrix::zeros(k, k);
        for j in 0..k {
            let row = normalised(&r[k + j * k..k + (j + 1) * k]);
            a.row_mut(j).copy_from_slice(&row);
        }
        // a structural zero, the row renormalised
        a.row_mut(0)[k - 1] = f64::NEG_INFINITY;
        let rest = lse(a.row(0).iter().copied());
        for v in a.row_mut(0) {
            *v -= rest;
        }
        let mut dur = RowMatrix::zeros(k, w);
        for s in 0..k {
            let row = normalised(&r[k + k * k + s * w..k + k * k + (s + 1) * w]);
            dur.row_mut(s).copy_from_slice(&row);
        }
        let base = k + k * k + k * w;
        let table = SegmentTable::from_fn(t, k, min, max, |b, d, s| {
            -3.0 * r[base + (b * k + s) * w + d - min] * d as f64
        })
        .unwrap();
        Case { pi, a, dur, table }
    }

    /// Every segmentation of frames `0 … e` with durations in `min … max`.
    fn segmentations(e: usize, min: usize, max: usize) -> Vec<Vec<(usize, usize)>> {
        fn go(
            b: usize,
            e: usize,
            min: usize,
            max: usize,
            cur: &mut Vec<(usize, usize)>,
            out: &mut Vec<Vec<(usize, usize)>>,
        ) {
            if b == e {
                out.push(cur.clone());
                return;
            }
            for d in min..=max {
                if b + d - 1 <= e {
                    cur.push((b, d));
                    go(b + d - 1, e, min, max, cur, out);
                    cur.pop();
                }
            }
        }
        let mut out = Vec::new();
        go(0, e, min, max, &mut Vec::new(), &mut out);
        out
    }

    /// `(log joint, segments)` of every segmentation and state assignment ending at `e`.
    fn brute_force(c: &Case, e: usize) -> Vec<(f64, Vec<Segment>)> {
        let k = c.table.n_states();
        let (min, max) = (c.table.min(), c.table.max());
        let mut all = Vec::new();
        for seg in segmentations(e, min, max) {
            let n = seg.len();
            for code in 0..k.pow(n as u32) {
                let states: Vec<usize> = (0..n).map(|i| (code / k.pow(i as u32)) % k).collect();
                let mut lp = c.pi[states[0]];
                for (i, &(b, d)) in seg.iter().enumerate() {
                    let s = states[i];
                    if i > 0 {
                        lp += c.a.row(states[i - 1])[s];
                    }
                    lp += c.dur.row(s)[d - min] + c.table.get(b, d, s);
                }
                let segs = seg
                    .iter()
                    .zip(&states)
                    .map(|(&(start, frames), &state)| Segment {
                        start,
                        frames,
                        state,
                    })
                    .collect();
                all.push((lp, segs));
            }
        }
        all
    }

    #[test]
    fn forward_backward_and_viterbi_match_brute_force_enumeration() {
        // the last: durations 5 and 6 cannot end on frame 7 (the last frame is 5)
        for (t, k, min, max, seed) in [
            (9, 2, 2, 4, 1),
            (10, 3, 2, 5, 2),
            (8, 2, 3, 3, 3),
            (8, 2, 5, 6, 4),
        ] {
            let c = case(t, k, min, max, seed);
            let post = semi_forward_backward(&c.pi, &c.a, &c.dur, &c.table).unwrap();
            // the last frame some segmentation ends on, by enumeration
            let want_end = (1..t)
                .rev()
                .find(|&e| !segmentations(e, min, max).is_empty())
                .unwrap();
            assert_eq!(post.end_frame, want_end);
            let all = brute_force(&c, want_end);
            let log_z = lse(all.iter().map(|x| x.0));
            assert!((post.log_likelihood - log_z).abs() < 1e-12, "{seed}");
            let (ll, e) = semi_log_likelihood(&c.pi, &c.a, &c.dur, &c.table).unwrap();
            assert!((ll - log_z).abs() < 1e-12);
            assert_eq!(e, want_end);
            // marginals
            let mut seg = std::collections::HashMap::new();
            let mut init = vec![0.0; k];
            let mut trans = vec![0.0; k * k];
            let mut durs = vec![0.0; k * (max - min + 1)];
            for (lp, segs) in &all {
                let p = (lp - log_z).exp();
                init[segs[0].state] += p;
                for (i, s) in segs.iter().enumerate() {
                    *seg.entry((s.start, s.frames, s.state)).or_insert(0.0) += p;
                    durs[s.state * (max - min + 1) + s.frames - min] += p;
                    if i > 0 {
                        trans[segs[i - 1].state * k + s.state] += p;
                    }
                }
            }
            for b in 0..t {
                for d in min..=max {
                    for s in 0..k {
                        let want = seg.get(&(b, d, s)).copied().unwrap_or(0.0);
                        let got = post.segments.get(b, d, s).max(0.0);
                        assert!(
                            (got - want).abs() < 1e-12,
                            "({b}, {d}, {s}) {got} vs {want}"
                        );
                    }
                }
            }
            for s in 0..k {
                assert!((post.initial[s] - init[s]).abs() < 1e-12);
                for j in 0..k {
                    assert!((post.transitions.row(s)[j] - trans[s * k + j]).abs() < 1e-12);
                }
                for d in min..=max {
                    let w = durs[s * (max - min + 1) + d - min];
                    assert!((post.durations.row(s)[d - min] - w).abs() < 1e-12);
                }
            }
            assert!((post.boundaries[0] - 1.0).abs() < 1e-12);
            let best = all
                .iter()
                .max_by(|x, y| x.0.partial_cmp(&y.0).unwrap())
                .unwrap();
            let path = semi_viterbi(&c.pi, &c.a, &c.dur, &c.table).unwrap();
            assert!((path.log_probability - best.0).abs() < 1e-12);
            assert_eq!(path.segments, best.1);
        }
    }

    /// One duration `S` is the fixed-length HMM: the same likelihood and posteriors as
    /// [`crate::forward_backward`] on the segments' emission matrix.
    #[test]
    fn a_single_duration_is_the_fixed_length_hmm() {
        let (t, k, s) = (23, 3, 4);
        let c = case(t, k, s, s, 9);
        let n = (t - 1) / (s - 1);
        let mut em = RowMatrix::zeros(n, k);
        for i in 0..n {
            for z in 0..k {
                em.row_mut(i)[z] = c.table.get(i * (s - 1), s, z);
            }
        }
        let fb = crate::forward_backward(&c.pi, &c.a, &em, crate::Pairwise::Summed).unwrap();
        let post = semi_forward_backward(&c.pi, &c.a, &c.dur, &c.table).unwrap();
        // log p_k(S) = 0 for a single duration
        assert!(c.dur.as_slice().iter().all(|v| v.abs() < 1e-15));
        assert!((post.log_likelihood - fb.log_likelihood).abs() < 1e-10);
        for i in 0..n {
            for z in 0..k {
                let g = post.segments.get(i * (s - 1), s, z);
                assert!((g - fb.gamma.row(i)[z]).abs() < 1e-10);
            }
        }
        let xi = fb.xi_sum.unwrap();
        for j in 0..k {
            for z in 0..k {
                assert!((post.transitions.row(j)[z] - xi.row(j)[z]).abs() < 1e-10);
            }
        }
        let v = crate::viterbi(&c.pi, &c.a, &em).unwrap();
        let path = semi_viterbi(&c.pi, &c.a, &c.dur, &c.table).unwrap();
        let states: Vec<usize> = path.segments.iter().map(|x| x.state).collect();
        assert_eq!(states, v.states);
        assert!((path.log_probability - v.log_probability).abs() < 1e-10);
    }

    #[test]
    fn bad_operands_are_refused() {
        assert!(SegmentTable::new(10, 2, 1, 3).is_err());
        assert!(SegmentTable::new(10, 2, 4, 3).is_err());
        assert!(SegmentTable::new(10, 0, 2, 3).is_err());
        let c = case(9, 2, 2, 4, 1);
        assert!(semi_forward_backward(&c.pi[..1], &c.a, &c.dur, &c.table).is_err());
        let short = SegmentTable::new(1, 2, 2, 4).unwrap();
        assert!(matches!(
            semi_log_likelihood(&c.pi, &c.a, &c.dur, &short),
            Err(HmmError::EmptySequence { .. })
        ));
        let mut nan = c.table.clone();
        nan.set(0, 2, 1, f64::NAN);
        assert!(matches!(
            semi_viterbi(&c.pi, &c.a, &c.dur, &nan),
            Err(HmmError::NonFiniteLogLikelihood { .. })
        ));
        let impossible = SegmentTable::new(9, 2, 2, 4).unwrap();
        assert!(matches!(
            semi_log_likelihood(&c.pi, &c.a, &c.dur, &impossible),
            Err(HmmError::ImpossibleObservation { .. })
        ));
    }
}
