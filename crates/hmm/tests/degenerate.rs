//! Degenerate inputs give typed errors naming what is wrong, never NaN.

use crate::common;

use common::DiscreteEmission;
use hmm::{
    BaumWelchParams, Emission, EmissionStage, GaussianEmission, GaussianInit, Hmm, HmmError,
    Operand, Pairwise, RowMatrix, Setting,
};

fn discrete_model() -> Hmm<DiscreteEmission> {
    // Symbol 2 is impossible under every state.
    let em = DiscreteEmission {
        probs: vec![vec![0.7, 0.3, 0.0], vec![0.2, 0.8, 0.0]],
    };
    Hmm::new(
        vec![0.5, 0.5],
        RowMatrix::from_rows(&[vec![0.9, 0.1], vec![0.3, 0.7]]).unwrap(),
        em,
    )
    .unwrap()
}

#[test]
fn impossible_observation_names_sequence_and_step() {
    let model = discrete_model();
    let seqs = vec![vec![0, 1, 1, 0], vec![0, 1, 0, 2, 1]];
    let err = model.score_sequences(&seqs).unwrap_err();
    assert!(
        matches!(
            err,
            HmmError::ImpossibleObservation {
                sequence: 1,
                step: 3
            }
        ),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        "sequence 1 is impossible under the model at step 3"
    );
    assert!(matches!(
        model.posteriors(&seqs[1], Pairwise::Summed),
        Err(HmmError::ImpossibleObservation {
            sequence: 0,
            step: 3
        })
    ));
    assert!(matches!(
        model.viterbi(&seqs[1]),
        Err(HmmError::ImpossibleObservation {
            sequence: 0,
            step: 3
        })
    ));
}

#[test]
fn impossible_through_structural_zeros() {
    // State 1 only emits symbol 1 and is absorbing; state 0 only emits 0: "1 then 0" is
    // impossible although each symbol alone is possible.
    let em = DiscreteEmission {
        probs: vec![vec![1.0, 0.0], vec![0.0, 1.0]],
    };
    let model = Hmm::new(
        vec![1.0, 0.0],
        RowMatrix::from_rows(&[vec![0.5, 0.5], vec![0.0, 1.0]]).unwrap(),
        em,
    )
    .unwrap();
    assert!(model.score(&[0, 0, 1, 1]).unwrap().is_finite());
    assert!(matches!(
        model.score(&[0, 1, 0]),
        Err(HmmError::ImpossibleObservation {
            sequence: 0,
            step: 2
        })
    ));
    assert!(matches!(
        model.score(&[1]),
        Err(HmmError::ImpossibleObservation {
            sequence: 0,
            step: 0
        })
    ));
}

#[test]
fn empty_sequences_are_errors() {
    let model = discrete_model();
    let seqs: Vec<Vec<usize>> = vec![vec![0, 1], vec![], vec![1]];
    assert!(matches!(
        model.score_sequences(&seqs),
        Err(HmmError::EmptySequence { sequence: 1 })
    ));
    assert!(matches!(
        model.score(&[]),
        Err(HmmError::EmptySequence { sequence: 0 })
    ));
    let g = gaussian();
    let gseqs: Vec<Vec<Vec<f64>>> = vec![vec![vec![0.0]], vec![vec![1.0]], vec![]];
    let err = BaumWelchParams::new()
        .build()
        .unwrap()
        .fit(g, &gseqs, |_| {})
        .unwrap_err();
    assert!(matches!(err, HmmError::EmptySequence { sequence: 2 }));
    let err = BaumWelchParams::new()
        .build()
        .unwrap()
        .fit(gaussian(), &Vec::<Vec<Vec<f64>>>::new(), |_| {})
        .unwrap_err();
    assert!(matches!(err, HmmError::NoSequences));
}

fn gaussian() -> Hmm<GaussianEmission> {
    let em = GaussianEmission::new(
        &RowMatrix::from_rows(&[vec![0.0], vec![2.0]]).unwrap(),
        &[
            RowMatrix::from_rows(&[vec![1.0]]).unwrap(),
            RowMatrix::from_rows(&[vec![1.0]]).unwrap(),
        ],
    )
    .unwrap();
    Hmm::new(
        vec![0.5, 0.5],
        RowMatrix::from_rows(&[vec![0.5, 0.5], vec![0.5, 0.5]]).unwrap(),
        em,
    )
    .unwrap()
}

#[test]
fn construction_validates_probabilities() {
    let em = || DiscreteEmission {
        probs: vec![vec![1.0]; 2],
    };
    let a = |rows: &[Vec<f64>]| RowMatrix::from_rows(rows).unwrap();
    let good = a(&[vec![0.5, 0.5], vec![0.5, 0.5]]);
    let err = Hmm::new(vec![0.5, 0.5], a(&[vec![0.5, 0.5], vec![0.6, 0.5]]), em()).unwrap_err();
    assert!(
        matches!(err, HmmError::TransitionRowNotStochastic { row: 1, .. }),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        "row 1 of the transition matrix sums to 1.1, expected 1"
    );
    assert!(matches!(
        Hmm::new(vec![0.5, 0.5], a(&[vec![1.5, -0.5], vec![0.5, 0.5]]), em()),
        Err(HmmError::InvalidTransitionProbability {
            row: 0,
            column: 0,
            ..
        })
    ));
    assert!(matches!(
        Hmm::new(
            vec![0.5, 0.5],
            a(&[vec![0.5, 0.5], vec![f64::NAN, 0.5]]),
            em()
        ),
        Err(HmmError::InvalidTransitionProbability {
            row: 1,
            column: 0,
            ..
        })
    ));
    assert!(matches!(
        Hmm::new(vec![0.5, 0.6], good.clone(), em()),
        Err(HmmError::InitialNotStochastic { .. })
    ));
    assert!(matches!(
        Hmm::new(vec![-0.5, 1.5], good.clone(), em()),
        Err(HmmError::InvalidInitialProbability { state: 0, .. })
    ));
    assert!(matches!(
        Hmm::new(vec![1.0], good.clone(), em()),
        Err(HmmError::StateCountMismatch {
            operand: Operand::TransitionMatrix,
            expected: 1,
            found: 2
        })
    ));
    assert!(matches!(
        Hmm::new(vec![1.0 / 3.0; 3], RowMatrix::filled(3, 3, 1.0 / 3.0), em()),
        Err(HmmError::StateCountMismatch {
            operand: Operand::Emission,
            expected: 3,
            found: 2
        })
    ));
    assert!(matches!(
        Hmm::new(vec![0.5, 0.5], RowMatrix::zeros(2, 3), em()),
        Err(HmmError::NotSquare { rows: 2, cols: 3 })
    ));
    // Rows within 1e-9 of stochastic are accepted.
    assert!(Hmm::new(vec![0.5, 0.5 + 5e-10], good, em()).is_ok());
}

/// An emission returning NaN at a given place.
struct NanEmission;

#[derive(Debug, thiserror::Error)]
#[error("never")]
struct Never;

impl Emission for NanEmission {
    type Sequence = [f64];
    type SequenceBuf = Vec<f64>;
    type Observation = f64;
    type Error = Never;
    fn n_states(&self) -> usize {
        2
    }
    fn n_steps(&self, s: &[f64]) -> usize {
        s.len()
    }
    fn log_likelihoods(&self, s: &[f64], out: &mut RowMatrix) -> Result<(), Never> {
        for (n, &y) in s.iter().enumerate() {
            out[(n, 0)] = -y * y;
            out[(n, 1)] = if y > 10.0 { f64::NAN } else { -y };
        }
        Ok(())
    }
    fn sample<R: rand::Rng + ?Sized>(
        &self,
        _: usize,
        _: Option<&f64>,
        _: &mut R,
    ) -> Result<f64, Never> {
        Ok(0.0)
    }
    fn assemble_sequence(&self, o: Vec<f64>) -> Result<Vec<f64>, Never> {
        Ok(o)
    }
    fn n_free_params(&self) -> usize {
        0
    }
}

#[test]
fn nan_log_likelihood_is_reported() {
    let model = Hmm::new(
        vec![0.5, 0.5],
        RowMatrix::from_rows(&[vec![0.5, 0.5], vec![0.5, 0.5]]).unwrap(),
        NanEmission,
    )
    .unwrap();
    let seqs = vec![vec![1.0, 2.0], vec![1.0, 2.0, 11.0]];
    assert!(matches!(
        model.score_sequences(&seqs),
        Err(HmmError::NonFiniteLogLikelihood {
            sequence: 1,
            step: 2,
            state: 1,
            ..
        })
    ));
}

#[test]
fn gaussian_observation_errors_name_sequence_and_step() {
    let seqs: Vec<Vec<Vec<f64>>> = vec![
        vec![vec![0.0], vec![1.0]],
        vec![vec![0.0], vec![1.0], vec![0.5, 0.5]],
    ];
    let err = BaumWelchParams::new()
        .build()
        .unwrap()
        .fit(gaussian(), &seqs, |_| {})
        .unwrap_err();
    match &err {
        HmmError::Emission {
            stage: EmissionStage::LogLikelihoods { sequence: 1 },
            source,
        } => {
            assert!(matches!(
                source.downcast_ref::<HmmError>(),
                Some(HmmError::ObservationDimension {
                    step: 2,
                    expected: 1,
                    found: 2
                })
            ));
        }
        other => panic!("{other:?}"),
    }
    let seqs: Vec<Vec<Vec<f64>>> = vec![vec![vec![0.0], vec![f64::INFINITY]]];
    let err = gaussian().score_sequences(&seqs).unwrap_err();
    assert!(matches!(
        err,
        HmmError::Emission {
            stage: EmissionStage::LogLikelihoods { sequence: 0 },
            ..
        }
    ));
    // Initialisation from no data.
    let none: Vec<Vec<Vec<f64>>> = vec![vec![]];
    let err = BaumWelchParams::new()
        .build()
        .unwrap()
        .fit_from_data::<GaussianEmission, _, _, _>(&GaussianInit::default(), 2, &none, |_| {})
        .unwrap_err();
    assert!(
        matches!(
            err,
            HmmError::Emission {
                stage: EmissionStage::Initialize,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn invalid_settings_are_rejected() {
    let e = |p: BaumWelchParams| p.build().unwrap_err();
    assert!(matches!(
        e(BaumWelchParams::new().tol(-1.0)),
        HmmError::InvalidSetting {
            setting: Setting::Tolerance,
            ..
        }
    ));
    assert!(matches!(
        e(BaumWelchParams::new().pseudo_count(f64::NAN)),
        HmmError::InvalidSetting {
            setting: Setting::PseudoCount,
            ..
        }
    ));
    assert!(matches!(
        e(BaumWelchParams::new().n_init(0)),
        HmmError::InvalidSetting {
            setting: Setting::Restarts,
            ..
        }
    ));
    assert!(matches!(
        e(BaumWelchParams::new().min_responsibility(-1.0)),
        HmmError::InvalidSetting {
            setting: Setting::MinResponsibility,
            ..
        }
    ));
}

#[test]
fn single_identical_observations_do_not_break_gaussian_fit() {
    // Fewer distinct points than states and zero data variance: the floor keeps everything
    // positive definite; nothing is NaN.
    let seqs: Vec<Vec<Vec<f64>>> = vec![vec![vec![1.0, 1.0]; 5], vec![vec![1.0, 1.0]; 3]];
    let (model, report) = BaumWelchParams::new()
        .max_iter(5)
        .build()
        .unwrap()
        .fit_from_data::<GaussianEmission, _, _, _>(&GaussianInit::default(), 3, &seqs, |_| {})
        .unwrap();
    assert!(report.history.iter().all(|v| v.is_finite()));
    for k in 0..3 {
        assert!(model.emission().covariance(k).iter().all(|v| v.is_finite()));
    }
}
