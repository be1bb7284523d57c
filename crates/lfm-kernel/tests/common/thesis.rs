//! The thesis' synthetic generating model (§7.1, Table 1) and helpers to sample from it and
//! score segmentations.

#![allow(dead_code)]

use lfm_kernel::{
    FirstPoint, HmmLfm, LfmEmission, LfmParams, LfmState, NoiseVar, Trajectory, linspace,
};

/// 3 states, 4 outputs, 1 force; sensitivities 1; noise variances 5e-4, 5e-3, 2.5e-3, 8e-4.
pub fn generating_model() -> HmmLfm {
    let springs = [
        [3.0, 1.0, 2.5, 10.0],
        [1.0, 3.5, 9.0, 5.0],
        [5.0, 8.0, 4.5, 1.0],
    ];
    let dampers = [
        [1.0, 3.0, 7.5, 10.0],
        [3.0, 10.0, 0.5, 0.1],
        [6.0, 5.0, 4.0, 9.0],
    ];
    let lengthscales = [10.0, 2.0, 5.0];
    let noise = vec![5e-4, 5e-3, 2.5e-3, 8e-4];
    let states = (0..3)
        .map(|k| LfmState {
            params: LfmParams::new(
                springs[k].to_vec(),
                dampers[k].to_vec(),
                vec![vec![1.0]; 4],
                vec![lengthscales[k]],
            )
            .expect("valid"),
            noise: NoiseVar::new(noise.clone()).expect("valid"),
            start: None,
        })
        .collect();
    let em =
        LfmEmission::new(linspace(0.1, 5.1, 20), FirstPoint::Condition, states).expect("emission");
    HmmLfm::from_parts(
        (0..4).map(|i| format!("y{i}")).collect(),
        1.0,
        vec![0.1, 0.3, 0.6],
        &[
            vec![0.8, 0.1, 0.1],
            vec![0.6, 0.3, 0.1],
            vec![0.3, 0.2, 0.5],
        ],
        em,
    )
    .expect("model")
}

/// `n` trajectories of `segments` segments, seeded.
pub fn sample_set(
    model: &HmmLfm,
    n: usize,
    segments: usize,
    seed: u64,
) -> (Vec<Trajectory>, Vec<Vec<usize>>) {
    (0..n)
        .map(|i| {
            model
                .sample(
                    segments,
                    seed.wrapping_mul(1_000_003).wrapping_add(i as u64),
                )
                .expect("sample")
        })
        .unzip()
}

/// Fraction of segments labelled correctly under the best relabelling of the decoded states,
/// and that relabelling (`perm[true_state] = decoded_state`).
pub fn best_permutation_accuracy(
    decoded: &[Vec<usize>],
    truth: &[Vec<usize>],
    k: usize,
) -> (f64, Vec<usize>) {
    fn perms(k: usize) -> Vec<Vec<usize>> {
        if k == 1 {
            return vec![vec![0]];
        }
        let mut out = Vec::new();
        for p in perms(k - 1) {
            for pos in 0..k {
                let mut q = p.clone();
                q.insert(pos, k - 1);
                out.push(q);
            }
        }
        out
    }
    let total: usize = truth.iter().map(Vec::len).sum();
    let mut best = (0.0, vec![]);
    for p in perms(k) {
        let ok: usize = decoded
            .iter()
            .zip(truth)
            .map(|(d, t)| d.iter().zip(t).filter(|&(&a, &b)| a == p[b]).count())
            .sum();
        let acc = ok as f64 / total as f64;
        if acc > best.0 {
            best = (acc, p);
        }
    }
    best
}

/// Numbers of a Python repr array, in order.
pub fn numbers(s: &str) -> Vec<f64> {
    s.split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e' || c == '+'))
        .filter(|t| !t.is_empty() && t.chars().any(|c| c.is_ascii_digit()))
        .map(|t| t.parse().expect("number"))
        .collect()
}

pub fn array_after<'a>(s: &'a str, key: &str) -> &'a str {
    let start = s.find(&format!("'{key}': array(")).expect("key") + key.len() + 10;
    let end = start + s[start..].find(')').expect("close");
    &s[start..end]
}

/// The thesis' trained walking model (`MO_MOCAP_3_forces.param`) in our schema: 3 states,
/// 4 outputs (the knees and elbows), 3 forces, χ = linspace(0.1, 5.1, 20), its shared noise
/// copied into every state, input_scale 102.121.
pub fn walking_model(shared: &std::path::Path, fp: FirstPoint) -> HmmLfm {
    let text = std::fs::read_to_string(shared.join("data/cmu/derived/MO_MOCAP_3_forces.param"))
        .expect("read");
    let parts: Vec<&str> = text.split('#').collect();
    let (k, d, q) = (3, 4, 3);
    let spring = numbers(array_after(parts[0], "spring"));
    let damper = numbers(array_after(parts[0], "damper"));
    let ls = numbers(array_after(parts[0], "lengthscales"));
    let sensi = numbers(array_after(parts[0], "sensi"));
    let noise = numbers(array_after(parts[0], "noise_var"));
    let a = numbers(parts[1]);
    let pi = numbers(parts[2]);
    assert_eq!(
        (
            spring.len(),
            damper.len(),
            ls.len(),
            sensi.len(),
            noise.len(),
            a.len(),
            pi.len()
        ),
        (12, 12, 9, 36, 4, 9, 3)
    );
    let states = (0..k)
        .map(|s| LfmState {
            params: LfmParams::from_flat(
                spring[s * d..(s + 1) * d].to_vec(),
                damper[s * d..(s + 1) * d].to_vec(),
                sensi[s * d * q..(s + 1) * d * q].to_vec(),
                ls[s * q..(s + 1) * q].to_vec(),
            )
            .expect("valid"),
            noise: NoiseVar::new(noise.clone()).expect("noise"),
            start: None,
        })
        .collect();
    let em = LfmEmission::new(linspace(0.1, 5.1, 20), fp, states).expect("emission");
    let rows: Vec<Vec<f64>> = a.chunks(3).map(<[f64]>::to_vec).collect();
    let names = ["ltibia.rx", "rtibia.rx", "lradius.rx", "rradius.rx"]
        .map(String::from)
        .to_vec();
    HmmLfm::from_parts(names, 102.121, pi, &rows, em).expect("model")
}
