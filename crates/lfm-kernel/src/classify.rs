//! Classification of trajectories by comparing models: the log-likelihood of a trajectory
//! under each model, in the data's units, and the posterior over the models
//! (`docs/model.md`, *Classification*).

use crate::lfm_error::LfmError;
use crate::model::HmmLfm;
use crate::options::{FitOption, OptionError};
use crate::trajectory::Trajectory;

/// One trajectory classified by [`classify`]: entries per model, in the order given.
#[derive(Debug, Clone, PartialEq)]
pub struct Classification {
    /// `log p(Y | model)` in the data's units.
    pub log_likelihood: Vec<f64>,
    /// `log_likelihood / frames scored` (the same frames under every model).
    pub per_frame: Vec<f64>,
    /// `p(model | Y) ∝ p(model) p(Y | model)`; sums to 1.
    pub posterior: Vec<f64>,
    /// The model of largest posterior (the first of several equal ones).
    pub label: usize,
    /// Frames scored under every model.
    pub n_frames: usize,
}

/// Checks that `models` can be compared on the same data: at least one, and every model with
/// the first one's outputs (names and order), segment length, first-point mode and learned
/// start or none, so that each scores exactly the same values of a trajectory.
///
/// # Errors
/// [`LfmError::InvalidOption`] (`models`) naming the first model that differs and how.
pub fn check_comparable(models: &[&HmmLfm]) -> Result<(), LfmError> {
    let Some(first) = models.first() else {
        return Err(OptionError::new(FitOption::Models, "[]", "at least one model").into());
    };
    for (i, m) in models.iter().enumerate().skip(1) {
        if let Some(how) = difference(m, first) {
            return Err(OptionError::new(
                FitOption::Models,
                format!("models[{i}]"),
                format!("a model that scores the same values as models[0]; it has {how}"),
            )
            .into());
        }
    }
    Ok(())
}

/// What keeps `a` and `b` from scoring the same values of a trajectory, if anything: their
/// outputs (names and order), segment lengths, first-point modes or learned starts, as
/// "`<a's>` (against `<b's>`)".
pub fn difference(a: &HmmLfm, b: &HmmLfm) -> Option<String> {
    let (ea, eb) = (a.emission(), b.emission());
    let has = |x: bool| {
        if x {
            "a learned start"
        } else {
            "no learned start"
        }
    };
    if a.outputs() != b.outputs() {
        Some(format!(
            "outputs {} (against {})",
            a.outputs().join(", "),
            b.outputs().join(", ")
        ))
    } else if ea.segment_len() != eb.segment_len() || a.segment_lengths() != b.segment_lengths() {
        let text = |m: &HmmLfm| match m.segment_lengths() {
            (x, y) if x == y => x.to_string(),
            (x, y) => format!("{x}-{y}"),
        };
        Some(format!(
            "segments of {} frames (against {})",
            text(a),
            text(b)
        ))
    } else if ea.first_point() != eb.first_point() {
        Some(format!(
            "first-point mode {} (against {})",
            ea.first_point(),
            eb.first_point()
        ))
    } else if ea.has_start() != eb.has_start() {
        Some(format!(
            "{} (against {})",
            has(ea.has_start()),
            has(eb.has_start())
        ))
    } else {
        None
    }
}

/// Classifies `t` (user units) by the models' likelihoods: `p(model | Y) ∝ p(model)
/// p(Y | model)`, with `class_prior` the prior probabilities of the models (positive; they
/// are normalised; `None`: uniform).
///
/// # Errors
/// As [`check_comparable`]; [`LfmError::InvalidOption`] (`class_prior`) for a prior of the
/// wrong length or not positive and finite; the errors of [`HmmLfm::score_details`].
pub fn classify(
    models: &[&HmmLfm],
    t: &Trajectory,
    class_prior: Option<&[f64]>,
) -> Result<Classification, LfmError> {
    check_comparable(models)?;
    let k = models.len();
    let log_prior: Vec<f64> = match class_prior {
        None => vec![-(k as f64).ln(); k],
        Some(p) => {
            if p.len() != k {
                return Err(OptionError::new(
                    FitOption::ClassPrior,
                    format!("{} values", p.len()),
                    format!("one per model ({k})"),
                )
                .into());
            }
            if let Some((i, v)) = p
                .iter()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && **v > 0.0))
            {
                return Err(OptionError::new(
                    FitOption::ClassPrior,
                    format!("class_prior[{i}] = {v}"),
                    "a positive number",
                )
                .into());
            }
            let total: f64 = p.iter().sum();
            p.iter().map(|v| (v / total).ln()).collect()
        }
    };
    let mut log_likelihood = Vec::with_capacity(k);
    let mut per_frame = Vec::with_capacity(k);
    let mut n_frames = 0;
    for m in models {
        let s = m.score_details(t)?;
        n_frames = s.n_frames;
        per_frame.push(s.per_frame());
        log_likelihood.push(s.log_likelihood);
    }
    let joint: Vec<f64> = log_likelihood
        .iter()
        .zip(&log_prior)
        .map(|(l, p)| l + p)
        .collect();
    let top = joint.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !top.is_finite() {
        return Err(OptionError::new(
            FitOption::Models,
            format!("log-likelihoods {log_likelihood:?}"),
            "a finite log-likelihood under at least one model",
        )
        .into());
    }
    let weights: Vec<f64> = joint.iter().map(|j| (j - top).exp()).collect();
    let total: f64 = weights.iter().sum();
    let posterior: Vec<f64> = weights.iter().map(|w| w / total).collect();
    let label = (0..k)
        .find(|&i| joint[i] == top)
        .expect("a finite largest entry");
    Ok(Classification {
        log_likelihood,
        per_frame,
        posterior,
        label,
        n_frames,
    })
}
