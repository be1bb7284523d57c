//! Comparing state paths up to a relabelling of the states.

use pathfinding::kuhn_munkres::kuhn_munkres;
use pathfinding::matrix::Matrix;

/// The share of steps on which two state paths agree after the best one-to-one relabelling of
/// the states of `b`: a maximum-weight matching on the paths' co-occurrence counts (the
/// Hungarian algorithm, so any number of states). 1 for paths that are equal up to labels;
/// `None` when the paths are empty or differ in length.
///
/// ```
/// assert_eq!(hmm::agreement(&[0, 0, 1, 2], &[2, 2, 0, 1]), Some(1.0));
/// assert_eq!(hmm::agreement(&[0, 0, 1, 1], &[1, 1, 1, 0]), Some(0.75));
/// assert_eq!(hmm::agreement(&[0], &[0, 1]), None);
/// ```
pub fn agreement(a: &[usize], b: &[usize]) -> Option<f64> {
    if a.is_empty() || a.len() != b.len() {
        return None;
    }
    let k = a.iter().chain(b).max().map_or(0, |m| m + 1);
    let mut counts = Matrix::new(k, k, 0i64);
    for (&x, &y) in a.iter().zip(b) {
        counts[(x, y)] += 1;
    }
    let (matched, _) = kuhn_munkres(&counts);
    Some(matched as f64 / a.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force over every relabelling.
    fn brute(a: &[usize], b: &[usize], k: usize) -> f64 {
        fn perms(k: usize) -> Vec<Vec<usize>> {
            if k == 0 {
                return vec![vec![]];
            }
            let mut out = Vec::new();
            for p in perms(k - 1) {
                for i in 0..=p.len() {
                    let mut q = p.clone();
                    q.insert(i, k - 1);
                    out.push(q);
                }
            }
            out
        }
        perms(k)
            .iter()
            .map(|p| a.iter().zip(b).filter(|&(&x, &y)| p[y] == x).count())
            .max()
            .unwrap() as f64
            / a.len() as f64
    }

    #[test]
    fn the_matching_is_the_best_relabelling() {
        let mut state = 12345u64;
        let mut next = |k: usize| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as usize) % k
        };
        for k in 1..=5 {
            for _ in 0..20 {
                let a: Vec<usize> = (0..30).map(|_| next(k)).collect();
                let b: Vec<usize> = a
                    .iter()
                    .map(|&x| if next(3) == 0 { next(k) } else { (x + 1) % k })
                    .collect();
                let got = agreement(&a, &b).unwrap();
                assert!((got - brute(&a, &b, k)).abs() < 1e-12, "k = {k}");
            }
        }
    }
}
