//! The second-order LFM covariance and its analytic gradient.
//!
//! # Formula
//! With `a = C/2`, the two roots of `λ² + Cλ + B` are `−g₁, −g₂`, `g₁,₂ = a ∓ δ`,
//! `δ = sqrt(a² − B)` (a complex square root: `δ = iω` when under-damped). The Green's
//! function is a divided difference, `G(s) = −φ_s[g₁, g₂]` with `φ_s(g) = e^{−gs}`, so
//!
//! ```text
//! K_ff((t,d),(t',d')) = Σ_q S_{d,q} S_{d',q} · Δ_d Δ_{d'} H_q(g, g'; t, t')
//! H_q(g, g'; t, t') = ∫₀ᵗ∫₀ᵗ' e^{−g(t−τ)} e^{−g'(t'−x)} e^{−(τ−x)²/l_q²} dx dτ
//!                   = √π l/2 /(g+g') · [A(g'; t, t') + A(g; t', t) − e^{−gt} B(g'; t') − e^{−g't'} B(g; t)]
//! A(g; x, y) = e^{ν²−g(y−x)} [erf((y−x)/l − ν) + erf(x/l + ν)],   ν = g l / 2
//! B(g; y)    = e^{ν²−g y}   [erf(y/l − ν) + erf(ν)]
//! ```
//!
//! where `Δ_d F = F[g₁, g₂] = (F(g₂) − F(g₁))/(g₂ − g₁)` is the divided difference in output
//! `d`'s root pair. This is eq. 14–18 of the thesis rearranged; the prefactor
//! `l√π S S'/(8 ω ω')` is `√π l/2 · 1/(2iω)(2iω')` with the sign of the two divided differences.
//!
//! # Numerics
//! - Every `e^P erfc(z)` is evaluated as `exp(P − z²)·erfcx(z)` with `P − z²` formed
//!   analytically (`−((y−x)/l)²`, `−g y − (x/l)²`, `−(y/l)²` or `−g y`), or by the reflection
//!   `2e^P − exp(P − z²)·erfcx(−z)` when `Re z < 0`, where `Re P ≤ 0`: nothing overflows.
//! - The divided difference is taken with the explicit two-node rule when the roots are well
//!   separated, and by Cauchy's integral `F[g₁,g₂] = (1/2πi)∮ F(z)/(z² − Cz + B) dz` on a circle
//!   around `a` (24-point trapezoidal rule, spectrally accurate: the error is about `(|δ|/r)^24`, and the
//!   switch to it at `|δ| = 0.2 r`, `r = min(max(2/t_max, C/20), C/4)`, keeps the explicit rule's
//!   cancellation to about `1e-14`) when `|δ|` is small, including
//!   `δ = 0` (critical damping). No branch divides by `ω`.
//! - Derivatives with respect to `B` and `C` act on the rule's weights (and, for the explicit
//!   rule, on its nodes through `∂H/∂g`); derivatives with respect to `l` are analytic.
//! - The Faddeeva evaluations depend on the time difference and on one time only, so they are
//!   computed once per distinct difference (`2S − 1` on a uniform grid of `S` times).
//! - A pair of explicit-rule nodes whose roots nearly cancel (`|g + g'| t_max < 0.1` and
//!   `|g + g'| < ρ/2`, `ρ = ½ min(1/t_max, 2/l)`: strongly over-damped or lightly damped outputs)
//!   is evaluated in the matrix as the mean of `H` over the circle of radius `ρ` around `g'`
//!   (`H` is entire in `g'`), where `1/(g + g')` no longer cancels. The gradient contraction
//!   keeps the closed form there.
//! - `K(0, ·) = 0` exactly: entries at time zero are set to zero.

use faer::{Mat, MatRef};
use num_complex::Complex64 as C64;

use crate::error::KernelError;
use crate::faddeeva::{erfcx, exp_erfc};
use crate::params::{LfmParams, NoiseVar};

const SQRT_PI: f64 = 1.772_453_850_905_516;
const INV_SQRT_PI: f64 = 0.564_189_583_547_756_3;
/// Number of trapezoidal nodes of the Cauchy-integral rule near critical damping.
const CONTOUR_NODES: usize = 24;
/// The contour rule is used when `|δ| < CONTOUR_SWITCH · r`.
const CONTOUR_SWITCH: f64 = 0.2;
/// A node pair whose roots sum to less than `SMALL_SUM / t_max` in modulus (a strongly
/// over-damped output's slow root with another, a lightly damped output's root with its
/// conjugate) loses about `1e-16 / (|z + z'| t_max)` of its value in the closed form's
/// `1/(z + z')` (more when `l ≫ t_max`). The matrix then evaluates that pair as the mean over
/// `MEAN_NODES` points on a circle of radius `ρ = MEAN_RADIUS · min(1/t_max, 2/l)` around the
/// second root, where the closed form is accurate: the pair's function is entire in each root,
/// so the mean is its value at the centre, and the trapezoidal rule's error is about
/// `(ρ t_max)^N / N!` (14 points: about `1e-15` of the largest entry against 32 points, 12
/// points `4e-14`); around a real root the points, and their tables, come in conjugate pairs,
/// so 7 tables per such root and force. `ρ ≤ 1/l` keeps `ν = z l/2` within ±½ on the circle (a wider circle
/// makes the closed form's terms grow like `e^{(ρl/2)²}`), and the pair qualifies only when
/// `|z + z'| < ρ/2`, so that no point of the circle comes near a zero sum.
const SMALL_SUM: f64 = 0.1;
const MEAN_NODES: usize = 14;
const MEAN_RADIUS: f64 = 0.5;
/// Contour radius `r = min(max(CONTOUR_RADIUS_T / t_max, a/10), a/2)`: large enough that the
/// explicit rule is accurate beyond the switch, small enough that `F` grows only by about
/// `e^{r t}` on it where its `e^{−gt}` parts matter.
const CONTOUR_RADIUS_T: f64 = 2.0;

/// Where a covariance is evaluated: a list of `(time, output)` points for the rows and one for
/// the columns, with the shared bookkeeping (distinct times, distinct time differences) that
/// lets the kernel call the Faddeeva function only once per distinct difference.
///
/// Build it once for a fixed set of times (e.g. the sample locations χ) and reuse it for every
/// parameter value.
#[derive(Debug, Clone)]
pub struct Layout {
    n_outputs: usize,
    row_u: Vec<usize>,
    row_out: Vec<usize>,
    col_u: Vec<usize>,
    col_out: Vec<usize>,
    /// Distinct times of rows and columns, sorted.
    u: Vec<f64>,
    /// Distinct differences `u[y] − u[x]` (within a few ulps).
    diffs: Vec<f64>,
    /// `diff_idx[x * nu + y]` indexes `diffs` for `u[y] − u[x]`.
    diff_idx: Vec<u32>,
    symmetric: bool,
    t_max: f64,
    rows_of: Vec<Vec<usize>>,
    cols_of: Vec<Vec<usize>>,
}

fn check_times(name: &'static str, t: &[f64]) -> Result<(), KernelError> {
    for (index, &value) in t.iter().enumerate() {
        if !value.is_finite() {
            return Err(KernelError::NonFinite { name, index, value });
        }
        if value < 0.0 {
            return Err(KernelError::NegativeTime { name, index, value });
        }
    }
    Ok(())
}

fn check_outputs(name: &'static str, o: &[usize], n_outputs: usize) -> Result<(), KernelError> {
    for (index, &output) in o.iter().enumerate() {
        if output >= n_outputs {
            return Err(KernelError::OutputOutOfRange {
                name,
                index,
                output,
                n_outputs,
            });
        }
    }
    Ok(())
}

impl Layout {
    /// Rows `(t[i], outputs_t[i])` against columns `(tp[j], outputs_tp[j])` for a model with
    /// `n_outputs` outputs.
    ///
    /// # Errors
    /// [`KernelError::ShapeMismatch`] when a time list and its output list differ in length,
    /// [`KernelError::NonFinite`] / [`KernelError::NegativeTime`] for bad times,
    /// [`KernelError::OutputOutOfRange`] for bad output indices.
    pub fn new(
        n_outputs: usize,
        t: &[f64],
        outputs_t: &[usize],
        tp: &[f64],
        outputs_tp: &[usize],
    ) -> Result<Self, KernelError> {
        Self::build(n_outputs, t, outputs_t, tp, outputs_tp, false)
    }

    /// A symmetric layout: the points `(t[i], outputs[i])` against themselves. The kernel is
    /// then computed on one triangle and mirrored, so it is symmetric to the last bit.
    ///
    /// # Errors
    /// As [`Layout::new`].
    pub fn symmetric(n_outputs: usize, t: &[f64], outputs: &[usize]) -> Result<Self, KernelError> {
        Self::build(n_outputs, t, outputs, t, outputs, true)
    }

    /// The time-major interleaved grid of every output at every time: row `i·D + d` is output
    /// `d` at `times[i]` (the layout of every vector this project exchanges).
    ///
    /// # Errors
    /// As [`Layout::new`].
    pub fn grid(n_outputs: usize, times: &[f64]) -> Result<Self, KernelError> {
        let (t, o) = grid_points(n_outputs, times);
        Self::symmetric(n_outputs, &t, &o)
    }

    /// Time-major interleaved grid rows against grid columns at other times.
    ///
    /// # Errors
    /// As [`Layout::new`].
    pub fn grid_cross(
        n_outputs: usize,
        times: &[f64],
        times_p: &[f64],
    ) -> Result<Self, KernelError> {
        let (t, o) = grid_points(n_outputs, times);
        let (tp, op) = grid_points(n_outputs, times_p);
        Self::new(n_outputs, &t, &o, &tp, &op)
    }

    fn build(
        n_outputs: usize,
        t: &[f64],
        outputs_t: &[usize],
        tp: &[f64],
        outputs_tp: &[usize],
        symmetric: bool,
    ) -> Result<Self, KernelError> {
        if t.len() != outputs_t.len() {
            return Err(KernelError::ShapeMismatch {
                name: "outputs_t",
                expected: t.len(),
                found: outputs_t.len(),
            });
        }
        if tp.len() != outputs_tp.len() {
            return Err(KernelError::ShapeMismatch {
                name: "outputs_tp",
                expected: tp.len(),
                found: outputs_tp.len(),
            });
        }
        check_times("t", t)?;
        check_times("tp", tp)?;
        check_outputs("outputs_t", outputs_t, n_outputs)?;
        check_outputs("outputs_tp", outputs_tp, n_outputs)?;

        let mut u: Vec<f64> = t.iter().chain(tp.iter()).copied().collect();
        u.sort_by(f64::total_cmp);
        u.dedup();
        let index_of = |x: f64| {
            u.binary_search_by(|p| p.total_cmp(&x))
                .expect("time in union")
        };
        let row_u: Vec<usize> = t.iter().map(|&x| index_of(x)).collect();
        let col_u: Vec<usize> = tp.iter().map(|&x| index_of(x)).collect();
        let t_max = u.last().copied().unwrap_or(0.0);

        // Distinct differences, merged within a few ulps of the largest time so that a uniform
        // grid gives 2S − 1 of them even when its points carry rounding.
        let nu = u.len();
        let mut all: Vec<(f64, u32)> = Vec::with_capacity(nu * nu);
        for x in 0..nu {
            for y in 0..nu {
                all.push((u[y] - u[x], (x * nu + y) as u32));
            }
        }
        all.sort_by(|a, b| a.0.total_cmp(&b.0));
        let tol = 8.0 * f64::EPSILON * t_max;
        let mut diffs = Vec::new();
        let mut diff_idx = vec![0u32; nu * nu];
        let mut start = f64::NEG_INFINITY;
        for &(v, k) in &all {
            if diffs.is_empty() || v - start > tol {
                start = v;
                diffs.push(v);
            }
            diff_idx[k as usize] = (diffs.len() - 1) as u32;
        }
        // The zero difference is represented by exactly 0.
        for dv in diffs.iter_mut() {
            if dv.abs() <= tol {
                *dv = 0.0;
            }
        }

        let mut rows_of = vec![Vec::new(); n_outputs];
        for (i, &d) in outputs_t.iter().enumerate() {
            rows_of[d].push(i);
        }
        let mut cols_of = vec![Vec::new(); n_outputs];
        for (j, &d) in outputs_tp.iter().enumerate() {
            cols_of[d].push(j);
        }
        Ok(Self {
            n_outputs,
            row_u,
            row_out: outputs_t.to_vec(),
            col_u,
            col_out: outputs_tp.to_vec(),
            u,
            diffs,
            diff_idx,
            symmetric,
            t_max,
            rows_of,
            cols_of,
        })
    }

    /// Number of rows.
    pub fn n_rows(&self) -> usize {
        self.row_u.len()
    }

    /// Number of columns.
    pub fn n_cols(&self) -> usize {
        self.col_u.len()
    }

    /// Number of outputs of the model this layout was built for.
    pub fn n_outputs(&self) -> usize {
        self.n_outputs
    }

    /// Whether rows and columns are the same points (the matrix is symmetric).
    pub fn is_symmetric(&self) -> bool {
        self.symmetric
    }

    /// Number of distinct time differences (the number of Faddeeva evaluations per root and
    /// force for the difference-dependent term).
    pub fn n_distinct_differences(&self) -> usize {
        self.diffs.len()
    }

    /// Output index of each row.
    pub fn row_outputs(&self) -> &[usize] {
        &self.row_out
    }

    /// Output index of each column.
    pub fn col_outputs(&self) -> &[usize] {
        &self.col_out
    }

    fn row_time(&self, i: usize) -> f64 {
        self.u[self.row_u[i]]
    }

    fn col_time(&self, j: usize) -> f64 {
        self.u[self.col_u[j]]
    }
}

/// The points of the time-major interleaved grid: `(times[i], d)` at index `i·D + d`.
pub fn grid_points(n_outputs: usize, times: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut t = Vec::with_capacity(times.len() * n_outputs);
    let mut o = Vec::with_capacity(times.len() * n_outputs);
    for &ti in times {
        for d in 0..n_outputs {
            t.push(ti);
            o.push(d);
        }
    }
    (t, o)
}

/// The per-node-pair sums of one block and force in the gradient contraction: given the
/// weighted sums of a pair's tables (`Σ ω φ`, `Σ ω ∂_l φ`, `Σ ω ψ₁`, `Σ ω ψ₂`, the last two the
/// `∂_g` parts of the row and the column node), the contributions to `K`'s sensitivity
/// factor, `l`, and both outputs' `B` and `C`.
#[derive(Default)]
struct PairSums {
    sk: C64,
    sl: C64,
    sb1: C64,
    sc1: C64,
    sb2: C64,
    sc2: C64,
}

impl PairSums {
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn add(&mut self, r1: &Rule, m: usize, r2: &Rule, n: usize, c: f64, l: f64, s: [C64; 4]) {
        let [s_phi, s_phil, s_psi1, s_psi2] = s;
        let inv_s = 1.0 / (r1.z[m] + r2.z[n]);
        let cs = c * inv_s;
        let h = cs * s_phi; // Σ ω H
        let (w1, w2) = (r1.w[m], r2.w[n]);
        let ww = w1 * w2;
        self.sk += ww * h;
        self.sl += ww * (h / l + cs * s_phil);
        if r1.moving {
            let hz = -h * inv_s + cs * s_psi1;
            self.sb1 += (r1.wb[m] * h + w1 * r1.zb[m] * hz) * w2;
            self.sc1 += (r1.wc[m] * h + w1 * r1.zc[m] * hz) * w2;
        } else {
            self.sb1 += r1.wb[m] * w2 * h;
            self.sc1 += r1.wc[m] * w2 * h;
        }
        if r2.moving {
            let hz2 = -h * inv_s + cs * s_psi2;
            self.sb2 += w1 * (r2.wb[n] * h + w2 * r2.zb[n] * hz2);
            self.sc2 += w1 * (r2.wc[n] * h + w2 * r2.zc[n] * hz2);
        } else {
            self.sb2 += w1 * r2.wb[n] * h;
            self.sc2 += w1 * r2.wc[n] * h;
        }
    }

    /// Adds the block's contributions (times `f`, the fold and symmetry factor) to `g`.
    fn apply(&self, g: &mut [f64], p: &LfmParams, d: usize, d2: usize, q: usize, f: f64) {
        let (s1, s2) = (p.sensitivity(d, q), p.sensitivity(d2, q));
        let ss = s1 * s2;
        let k0 = f * self.sk.re;
        g[p.index_sensitivity(d, q)] += s2 * k0;
        g[p.index_sensitivity(d2, q)] += s1 * k0;
        g[p.index_lengthscale(q)] += ss * f * self.sl.re;
        g[p.index_spring(d)] += ss * f * self.sb1.re;
        g[p.index_damper(d)] += ss * f * self.sc1.re;
        g[p.index_spring(d2)] += ss * f * self.sb2.re;
        g[p.index_damper(d2)] += ss * f * self.sc2.re;
    }
}

/// Which product of Ω with a node's per-time table a [`ZCols`] column holds.
const KB: usize = 0;
const KBL: usize = 1;
const KE: usize = 2;
const KBG: usize = 3;
const KUE: usize = 4;

/// The products `Ω[:, block d'] · h` of the symmetric point-wise weights with every per-time
/// table `h` of output d' (`b`, `∂_l b`, `e`, and for moving nodes `∂_g b`, `u∘e`), for each
/// force and each node that is not the conjugate of another (a conjugate node's products are
/// the conjugates: Ω is real). Column-major, real and imaginary parts in separate columns.
struct ZCols {
    data: Vec<f64>,
    np: usize,
    nu: usize,
    /// Per force and node: `b`, `∂_l b` (and `∂_g b` for moving nodes).
    nk_force: usize,
    /// Per node, the same for every force (`e = e^{−z u}` does not depend on `l`): `e` (and
    /// `u∘e` for moving nodes), after the per-force columns.
    nk_node: usize,
    node_base: usize,
    moving: bool,
    /// `slot[q * n_nodes + n] = (column group, conjugated)` of the per-force columns
    slot: Vec<(usize, bool)>,
    /// `node_slot[n]` likewise for the per-node columns
    node_slot: Vec<(usize, bool)>,
    n_nodes: usize,
}

/// One block (`nu` entries) of a complex product column, possibly conjugated.
struct ZView<'z> {
    re: &'z [f64],
    im: &'z [f64],
    sign: f64,
}

impl ZView<'_> {
    /// `Σ_x f[x] z[x]`
    fn dot(&self, f: &[C64]) -> C64 {
        let (mut re, mut im) = (0.0, 0.0);
        for ((&fx, &zr), &zi) in f.iter().zip(self.re).zip(self.im) {
            re += fx.re * zr - fx.im * zi * self.sign;
            im += fx.re * zi * self.sign + fx.im * zr;
        }
        C64::new(re, im)
    }
}

impl ZCols {
    fn new(
        om: &[f64],
        np: usize,
        nu: usize,
        d2: usize,
        rule: &Rule,
        tables: &[Vec<Table>],
        u: &[f64],
    ) -> Self {
        let (nk_force, nk_node) = if rule.moving { (3, 2) } else { (2, 1) };
        let n_nodes = rule.len();
        let mut slot = vec![(0, false); tables.len() * n_nodes];
        let mut own = Vec::new();
        for (q, ts) in tables.iter().enumerate() {
            if ts.is_empty() {
                continue;
            }
            for n in 0..n_nodes {
                slot[q * n_nodes + n] = match rule.conj_of[n] {
                    Some(src) => (slot[q * n_nodes + src].0, true),
                    None => {
                        own.push(&ts[n]);
                        (own.len() - 1, false)
                    }
                };
            }
        }
        let mut node_slot = vec![(0, false); n_nodes];
        let mut own_nodes = Vec::new();
        if let Some(ts) = tables.iter().find(|ts| !ts.is_empty()) {
            for n in 0..n_nodes {
                node_slot[n] = match rule.conj_of[n] {
                    Some(src) => (node_slot[src].0, true),
                    None => {
                        own_nodes.push(&ts[n]);
                        (own_nodes.len() - 1, false)
                    }
                };
            }
        }
        let node_base = nk_force * own.len();
        let ncr = 2 * (node_base + nk_node * own_nodes.len());
        let mut h = vec![0.0; nu * ncr];
        let mut put = |y: usize, c: usize, v: C64| {
            h[y * ncr + 2 * c] = v.re;
            h[y * ncr + 2 * c + 1] = v.im;
        };
        for (y, &uy) in u.iter().enumerate() {
            for (o, t) in own.iter().enumerate() {
                put(y, o * nk_force, t.b[y]);
                put(y, o * nk_force + 1, t.bl[y]);
                if rule.moving {
                    put(y, o * nk_force + 2, t.bg[y]);
                }
            }
            for (o, t) in own_nodes.iter().enumerate() {
                put(y, node_base + o * nk_node, t.eg[y]);
                if rule.moving {
                    put(y, node_base + o * nk_node + 1, t.eg[y] * uy);
                }
            }
        }
        let mut data = vec![0.0; np * ncr];
        // Ω is symmetric: its columns of block d' are its rows of block d'
        for y in 0..nu {
            let orow = &om[(d2 * nu + y) * np..(d2 * nu + y + 1) * np];
            for c in 0..ncr {
                let hv = h[y * ncr + c];
                if hv == 0.0 {
                    continue;
                }
                for (z, &o) in data[c * np..(c + 1) * np].iter_mut().zip(orow) {
                    *z += o * hv;
                }
            }
        }
        Self {
            data,
            np,
            nu,
            nk_force,
            nk_node,
            node_base,
            moving: rule.moving,
            slot,
            node_slot,
            n_nodes,
        }
    }

    /// Block `r` of the product of kind `k` for node `n` at force `q`.
    fn col(&self, q: usize, n: usize, k: usize, r: usize) -> ZView<'_> {
        let (c, conj) = match k {
            KE | KUE => {
                let (o, conj) = self.node_slot[n];
                (
                    self.node_base + o * self.nk_node + usize::from(k == KUE),
                    conj,
                )
            }
            _ => {
                let (o, conj) = self.slot[q * self.n_nodes + n];
                let j = match k {
                    KB => 0,
                    KBL => 1,
                    _ => 2,
                };
                (o * self.nk_force + j, conj)
            }
        };
        let at = |c: usize| &self.data[c * self.np + r * self.nu..c * self.np + (r + 1) * self.nu];
        ZView {
            re: at(2 * c),
            im: at(2 * c + 1),
            sign: if conj { -1.0 } else { 1.0 },
        }
    }
}

/// A quadrature rule for the divided difference `F[g₁, g₂] = Σ_m w_m F(z_m)` of one output,
/// with the derivatives of weights and nodes with respect to that output's `B` and `C`.
#[derive(Debug, Clone)]
struct Rule {
    z: Vec<C64>,
    w: Vec<C64>,
    wb: Vec<C64>,
    wc: Vec<C64>,
    zb: Vec<C64>,
    zc: Vec<C64>,
    /// `conj_of[m] = Some(k)`: node `m` (with its weights) is the conjugate of node `k`.
    conj_of: Vec<Option<usize>>,
    /// `Some(h)`: nodes `h..` are the conjugates of nodes `..h`, so for a real-valued `F`,
    /// `Σ_m w_m F(z_m) = 2 Re Σ_{m<h} w_m F(z_m)`.
    half: Option<usize>,
    /// Nodes move with `B` and `C` (explicit two-node rule): `∂H/∂g` is needed.
    moving: bool,
}

impl Rule {
    fn new(b: f64, c: f64, t_max: f64) -> Self {
        let a = 0.5 * c;
        let delta2 = 0.25 * c.mul_add(c, -4.0 * b); // a² − B without cancellation
        // r balances two cancellations: the e^{−gt} parts of F vary like e^{r t} on the circle
        // (wanting r ≲ 1/t), the stationary part like 1/g² (wanting r ∝ a). Where a·t is large
        // the e^{−gt} parts are negligible, so r may grow to a/10.
        let r = if t_max > 0.0 {
            (CONTOUR_RADIUS_T / t_max).max(0.1 * a).min(0.5 * a)
        } else {
            0.5 * a
        };
        if delta2.abs().sqrt() < CONTOUR_SWITCH * r {
            Self::contour(a, b, c, delta2, r)
        } else {
            Self::explicit(a, b, delta2)
        }
    }

    fn explicit(a: f64, b: f64, delta2: f64) -> Self {
        let (delta, g1, g2, conj_of, half) = if delta2 < 0.0 {
            let om = (-delta2).sqrt();
            (
                C64::new(0.0, om),
                C64::new(a, -om),
                C64::new(a, om),
                vec![None, Some(0)],
                Some(1),
            )
        } else {
            let beta = delta2.sqrt();
            let g2 = a + beta;
            let g1 = b / g2; // the slow root a − β without cancellation
            (
                C64::new(beta, 0.0),
                C64::new(g1, 0.0),
                C64::new(g2, 0.0),
                vec![None, None],
                None,
            )
        };
        let inv2d = 1.0 / (2.0 * delta);
        let inv4d3 = 1.0 / (4.0 * delta * delta * delta);
        Self {
            z: vec![g1, g2],
            w: vec![-inv2d, inv2d],
            wb: vec![-inv4d3, inv4d3],
            wc: vec![a * inv4d3, -a * inv4d3],
            zb: vec![inv2d, -inv2d],
            zc: vec![-g1 * inv2d, g2 * inv2d],
            conj_of,
            half,
            moving: true,
        }
    }

    fn contour(a: f64, b: f64, c: f64, delta2: f64, r: f64) -> Self {
        let n = CONTOUR_NODES;
        let h = n / 2;
        let mut rule = Self {
            z: vec![C64::new(0.0, 0.0); n],
            w: vec![C64::new(0.0, 0.0); n],
            wb: vec![C64::new(0.0, 0.0); n],
            wc: vec![C64::new(0.0, 0.0); n],
            zb: vec![C64::new(0.0, 0.0); n],
            zc: vec![C64::new(0.0, 0.0); n],
            conj_of: vec![None; n],
            half: Some(h),
            moving: false,
        };
        let _ = (b, c);
        for k in 0..h {
            let theta = std::f64::consts::PI * (2 * k + 1) as f64 / n as f64;
            let e = C64::from_polar(r, theta); // z − a
            let z = C64::new(a, 0.0) + e;
            let p = e * e - delta2; // z² − C z + B = (z − a)² − δ²
            let w = e / (n as f64 * p);
            let wb = -w / p;
            let wc = w * z / p;
            rule.z[k] = z;
            rule.w[k] = w;
            rule.wb[k] = wb;
            rule.wc[k] = wc;
            rule.z[h + k] = z.conj();
            rule.w[h + k] = w.conj();
            rule.wb[h + k] = wb.conj();
            rule.wc[h + k] = wc.conj();
            rule.conj_of[h + k] = Some(k);
        }
        rule
    }

    fn len(&self) -> usize {
        self.z.len()
    }
}

/// Per (output, root node, force): `A(z; u[x], u[y])`, `B(z; u[y])`, `e^{−z u[y]}` on the
/// distinct times, and their derivatives with respect to `z` and `l` when gradients are asked.
#[derive(Debug, Clone, Default)]
struct Table {
    a: Vec<C64>,
    b: Vec<C64>,
    eg: Vec<C64>,
    ag: Vec<C64>,
    al: Vec<C64>,
    bg: Vec<C64>,
    bl: Vec<C64>,
    /// `A = T(Δ) − eb[x]·eg[y]`: a function of the time difference minus a rank-one term.
    /// These are its parts: `eb` on the times and, per distinct difference, `T` of `A`, `∂_g A`
    /// and `∂_l A` (the rank-one parts of the derivatives follow from `eb`, `eg` and `gx`).
    eb: Vec<C64>,
    td: Vec<C64>,
    tdg: Vec<C64>,
    tdl: Vec<C64>,
    /// The rank-one parts' row vectors of `∂_l A` (`+ ebl[x]·eg[y]`) and `∂_g A`
    /// (`+ eb[x]·(u∘eg)[y] − ebg[x]·eg[y]`).
    ebl: Vec<C64>,
    ebg: Vec<C64>,
    /// `u∘eg`
    ueg: Vec<C64>,
}

impl Table {
    fn build(z: C64, l: f64, layout: &Layout, grads: bool, full: bool) -> Self {
        let u = &layout.u;
        let nu = u.len();
        let nu_ = C64::new(0.0, 0.0) + z * (0.5 * l); // ν = z l / 2
        let l2q = 0.25 * l * l;
        let inv_l = 1.0 / l;
        let inv_l2 = inv_l * inv_l;

        // Difference-dependent part of A: E1(Δ) = e^{ν² − zΔ} erfc(ν − Δ/l), Xa = e^{−(Δ/l)²}.
        let nd = layout.diffs.len();
        let mut e1 = Vec::with_capacity(nd);
        let mut xa = Vec::with_capacity(nd);
        for &dv in &layout.diffs {
            let x = (-(dv * inv_l) * (dv * inv_l)).exp();
            let za = nu_ - dv * inv_l;
            e1.push(exp_erfc(C64::new(x, 0.0), za, || {
                (z * (z * l2q - dv)).exp()
            }));
            xa.push(x);
        }
        // Time-dependent parts.
        let mut eg = Vec::with_capacity(nu);
        let mut eb = Vec::with_capacity(nu); // e^{−(x/l)²} erfcx(x/l + ν)
        let mut gx = Vec::with_capacity(nu); // e^{−(x/l)²}
        let mut b = Vec::with_capacity(nu);
        let mut xc = Vec::with_capacity(nu);
        let erfcx_nu = erfcx(nu_);
        for &y in u {
            let e = (-z * y).exp();
            let g = (-(y * inv_l) * (y * inv_l)).exp();
            eg.push(e);
            gx.push(g);
            eb.push(g * erfcx(nu_ + y * inv_l));
            let zc = nu_ - y * inv_l;
            let e3 = exp_erfc(C64::new(g, 0.0), zc, || (z * (z * l2q - y)).exp());
            b.push(e3 - e * erfcx_nu);
            xc.push(g);
        }
        let mut a = vec![C64::new(0.0, 0.0); if full { nu * nu } else { 0 }];
        for (x, &ebx) in eb.iter().enumerate().filter(|_| full) {
            for (y, &egy) in eg.iter().enumerate() {
                let k = x * nu + y;
                a[k] = e1[layout.diff_idx[k] as usize] - egy * ebx;
            }
        }
        let mut t = Self {
            a,
            b,
            eg,
            eb,
            ..Self::default()
        };
        if !grads {
            t.td = e1;
            return t;
        }
        let nul = nu_ * l; // ∂(ν²)/∂z = ν l
        let nuz = nu_ * z; // ∂(ν²)/∂l = ν z
        let two_over = 2.0 * INV_SQRT_PI;
        let nfull = if full { nu } else { 0 };
        let mut ag = vec![C64::new(0.0, 0.0); nfull * nfull];
        let mut al = vec![C64::new(0.0, 0.0); nfull * nfull];
        for x in 0..nfull {
            for y in 0..nu {
                let k = x * nu + y;
                let di = layout.diff_idx[k] as usize;
                let dv = layout.diffs[di];
                let av = t.a[k];
                let xav = xa[di];
                let xbv = t.eg[y] * gx[x];
                ag[k] = av * (nul - dv) - (l * INV_SQRT_PI) * (xav - xbv);
                al[k] = av * nuz
                    - two_over * (xav * (0.5 * z + dv * inv_l2) - xbv * (0.5 * z - u[x] * inv_l2));
            }
        }
        t.tdg = (e1.iter().zip(&xa).zip(&layout.diffs))
            .map(|((&e, &x), &dv)| e * (nul - dv) - (l * INV_SQRT_PI) * x)
            .collect();
        t.tdl = (e1.iter().zip(&xa).zip(&layout.diffs))
            .map(|((&e, &x), &dv)| e * nuz - two_over * x * (0.5 * z + dv * inv_l2))
            .collect();
        t.td = e1;
        t.ueg = t.eg.iter().zip(u).map(|(&e, &y)| e * y).collect();
        // al = av·νz − (2/√π)(xa (z/2 + Δ/l²) − eg[y] gx[x] (z/2 − u[x]/l²)),
        // ag = av·(νl − Δ) − (l/√π)(xa − eg[y] gx[x]), with Δ = u[y] − u[x]
        t.ebl = (0..nu)
            .map(|x| two_over * gx[x] * (0.5 * z - u[x] * inv_l2) - nuz * t.eb[x])
            .collect();
        t.ebg = (0..nu)
            .map(|x| t.eb[x] * (nul + u[x]) - (l * INV_SQRT_PI) * gx[x])
            .collect();
        let mut bg = Vec::with_capacity(nu);
        let mut bl = Vec::with_capacity(nu);
        for (yi, &y) in u.iter().enumerate() {
            let bv = t.b[yi];
            let xcv = xc[yi];
            let xdv = t.eg[yi];
            bg.push(bv * (nul - y) - (l * INV_SQRT_PI) * (xcv - xdv));
            bl.push(bv * nuz - two_over * (xcv * (0.5 * z + y * inv_l2) - xdv * (0.5 * z)));
        }
        t.ag = ag;
        t.al = al;
        t.bg = bg;
        t.bl = bl;
        t
    }

    fn conj(&self) -> Self {
        let c = |v: &Vec<C64>| v.iter().map(|x| x.conj()).collect::<Vec<_>>();
        Self {
            a: c(&self.a),
            b: c(&self.b),
            eg: c(&self.eg),
            ag: c(&self.ag),
            al: c(&self.al),
            bg: c(&self.bg),
            bl: c(&self.bl),
            eb: c(&self.eb),
            td: c(&self.td),
            tdg: c(&self.tdg),
            tdl: c(&self.tdl),
            ebl: c(&self.ebl),
            ebg: c(&self.ebg),
            ueg: c(&self.ueg),
        }
    }
}

/// Which nodes of the two rules to sum over, and the factor: a rule whose nodes come in
/// conjugate pairs is summed over one half and doubled (the sum is real).
fn fold_ranges(r1: &Rule, r2: &Rule) -> (std::ops::Range<usize>, std::ops::Range<usize>, f64) {
    match (r1.half, r2.half) {
        (Some(h), _) => (0..h, 0..r2.len(), 2.0),
        (None, Some(h)) => (0..r1.len(), 0..h, 2.0),
        (None, None) => (0..r1.len(), 0..r2.len(), 1.0),
    }
}

/// For each node `a` of one rule (`own`, with tables `own_t`), its factored coefficient
/// `Σ_b c(a, b)` and the vector `Σ_b c(a, b) b_b` over the times, summed over the nodes `b` of
/// the other rule (see [`KernelEval::matrix`]).
fn node_sums<'t>(
    own: std::ops::Range<usize>,
    other: std::ops::Range<usize>,
    own_t: &'t [Table],
    other_t: &[Table],
    nu: usize,
    coef: impl Fn(usize, usize) -> C64,
) -> Vec<(&'t Table, C64, Vec<C64>)> {
    let zero = C64::new(0.0, 0.0);
    own.map(|a| {
        let mut total = zero;
        let mut v = vec![zero; nu];
        for b in other.clone() {
            let c = coef(a, b);
            total += c;
            for (vi, &bi) in v.iter_mut().zip(&other_t[b].b) {
                *vi += c * bi;
            }
        }
        (&own_t[a], total, v)
    })
    .collect()
}

/// The weighted sums of one column node's tables against a block's weights Ω (see
/// [`KernelEval::contract`]): `⟨Ω, A⟩`, `⟨Ω, ∂_l A⟩`, `⟨Ω, ∂_g A⟩`, and the vectors over the
/// row times `Ω b`, `Ω ∂_l b`, `Ω ∂_g b`, `Ω e`, `Ω (u∘e)` (`e = e^{−z u}`).
struct ColSums {
    a: C64,
    al: C64,
    ag: C64,
    b: Vec<C64>,
    bl: Vec<C64>,
    bg: Vec<C64>,
    e: Vec<C64>,
    ue: Vec<C64>,
}

impl ColSums {
    fn conj(&self) -> Self {
        let c = |v: &[C64]| v.iter().map(|x| x.conj()).collect::<Vec<_>>();
        Self {
            a: self.a.conj(),
            al: self.al.conj(),
            ag: self.ag.conj(),
            b: c(&self.b),
            bl: c(&self.bl),
            bg: c(&self.bg),
            e: c(&self.e),
            ue: c(&self.ue),
        }
    }

    fn new(omega: &[f64], t: &Table, u: &[f64], moving: bool) -> Self {
        let nu = u.len();
        let zero = C64::new(0.0, 0.0);
        let mut s = Self {
            a: zero,
            al: zero,
            ag: zero,
            b: vec![zero; nu],
            bl: vec![zero; nu],
            bg: vec![zero; if moving { nu } else { 0 }],
            e: vec![zero; nu],
            ue: vec![zero; if moving { nu } else { 0 }],
        };
        for x in 0..nu {
            let orow = &omega[x * nu..(x + 1) * nu];
            let arow = &t.a[x * nu..(x + 1) * nu];
            let alrow = &t.al[x * nu..(x + 1) * nu];
            let (mut a, mut al, mut b, mut bl, mut e) = (zero, zero, zero, zero, zero);
            for y in 0..nu {
                let o = orow[y];
                a += o * arow[y];
                al += o * alrow[y];
                b += o * t.b[y];
                bl += o * t.bl[y];
                e += o * t.eg[y];
            }
            s.a += a;
            s.al += al;
            s.b[x] = b;
            s.bl[x] = bl;
            s.e[x] = e;
            if moving {
                let agrow = &t.ag[x * nu..(x + 1) * nu];
                let (mut ag, mut bg, mut ue) = (zero, zero, zero);
                for y in 0..nu {
                    let o = orow[y];
                    ag += o * agrow[y];
                    bg += o * t.bg[y];
                    ue += (o * u[y]) * t.eg[y];
                }
                s.ag += ag;
                s.bg[x] = bg;
                s.ue[x] = ue;
            }
        }
        s
    }
}

/// Receives the computed entries (and their partial derivatives) of the kernel matrix.
trait Sink {
    /// Entry `(i, j)` has value `v` and `∂K_ij/∂θ_p = g` for each `(p, g)` in `grads`
    /// (the same `p` may appear more than once: contributions add up).
    fn entry(&mut self, i: usize, j: usize, v: f64, grads: &[(usize, f64)]);
}

/// The LFM covariance evaluated for one parameter value on one [`Layout`]: holds the
/// special-function tables, so the matrix and any number of gradient contractions can be
/// formed from one set of Faddeeva evaluations.
#[derive(Debug, Clone)]
pub struct KernelEval<'a> {
    params: &'a LfmParams,
    layout: &'a Layout,
    rules: Vec<Rule>,
    /// `tables[(d * q_count + q)][m]`
    tables: Vec<Vec<Table>>,
    grads: bool,
    /// The tables include the full `S × S` arrays of `A`, `∂_g A`, `∂_l A` (only the per-pair
    /// paths, [`KernelEval::jacobian`] and [`KernelEval::contract_blockwise`], read them).
    full: bool,
}

impl<'a> KernelEval<'a> {
    /// Evaluates the special-function tables. With `grads = false` only the matrix can be
    /// formed (cheaper); with `grads = true` also [`KernelEval::contract`] and
    /// [`KernelEval::jacobian`].
    ///
    /// # Errors
    /// [`KernelError::ShapeMismatch`] if the layout was built for another number of outputs.
    pub fn new(
        params: &'a LfmParams,
        layout: &'a Layout,
        grads: bool,
    ) -> Result<Self, KernelError> {
        Self::build(params, layout, grads, false)
    }

    /// The same evaluation with the full per-node arrays, for the per-pair paths.
    fn with_full_tables(&self) -> Self {
        Self::build(self.params, self.layout, self.grads, true).expect("checked by new")
    }

    fn build(
        params: &'a LfmParams,
        layout: &'a Layout,
        grads: bool,
        full: bool,
    ) -> Result<Self, KernelError> {
        let d = params.n_outputs();
        if layout.n_outputs != d {
            return Err(KernelError::ShapeMismatch {
                name: "layout outputs",
                expected: d,
                found: layout.n_outputs,
            });
        }
        let q = params.n_forces();
        let rules: Vec<Rule> = (0..d)
            .map(|k| Rule::new(params.spring()[k], params.damper()[k], layout.t_max))
            .collect();
        // Only outputs that appear in the layout need tables.
        let used: Vec<bool> = (0..d)
            .map(|k| !layout.rows_of[k].is_empty() || !layout.cols_of[k].is_empty())
            .collect();
        let mut tables = Vec::with_capacity(d * q);
        for (k, rule) in rules.iter().enumerate() {
            for qi in 0..q {
                let l = params.lengthscale()[qi];
                let mut ts: Vec<Table> = Vec::with_capacity(rule.len());
                if used[k] {
                    for m in 0..rule.len() {
                        let t = match rule.conj_of[m] {
                            Some(src) => ts[src].conj(),
                            None => Table::build(rule.z[m], l, layout, grads, full),
                        };
                        ts.push(t);
                    }
                }
                tables.push(ts);
            }
        }
        Ok(Self {
            params,
            layout,
            rules,
            tables,
            grads,
            full,
        })
    }

    /// The noise-free covariance matrix `K_ff` (`n_rows × n_cols`).
    pub fn matrix(&self) -> Mat<f64> {
        self.matrix_with(MEAN_NODES, MEAN_RADIUS)
    }

    /// [`KernelEval::matrix`] with `n_mean` points on the small-sum pairs' circles.
    fn matrix_with(&self, n_mean: usize, mean_radius: f64) -> Mat<f64> {
        let lay = self.layout;
        let p = self.params;
        let nq = p.n_forces();
        let nu = lay.u.len();
        let ndf = lay.diffs.len();
        let zero = C64::new(0.0, 0.0);
        let mut k = Mat::<f64>::zeros(lay.n_rows(), lay.n_cols());
        // Within a block of outputs (d, d') and a force q, with c_mn = fold S S' c w_m w_n /
        // (z_m + z_n), an entry is Re of
        //   Σ_n γ_n A_n[x][y] + Σ_m δ_m A_m[y][x] − Σ_m e_m[x] P_m[y] − Σ_n e_n[y] R_n[x]
        // with γ_n = Σ_m c_mn, δ_m = Σ_n c_mn, P_m = Σ_n c_mn b_n, R_n = Σ_m c_mn b_m. Each
        // A = T(u[y] − u[x]) − eb[x] e[y] is a function of the time difference minus a rank-one
        // term, so the block is two functions of the difference (summed over nodes and forces)
        // minus a sum of rank-one terms:
        //   Re[Tc(Δ_xy) + Tr(Δ_yx) − Σ_n (γ_n eb_n + R_n)[x] e_n[y] − Σ_m e_m[x] (δ_m eb_m + P_m)[y]].
        // e = e^{−z u} does not depend on the force, and Re(f ē) = Re(f̄ e): every rank-one
        // term of a node, over all forces, and of its conjugate folds into one.
        let mut tc = vec![zero; ndf];
        let mut tr = vec![zero; ndf];
        // (e, f) of the rank-one terms f[x] e[y] (column nodes) and e[x] f[y] (row nodes)
        let mut cols: Vec<(usize, Vec<C64>)> = Vec::new();
        let mut rows: Vec<(usize, Vec<C64>)> = Vec::new();
        let mut blk = vec![0.0; nu * nu];
        // pairs with a small root sum (see SMALL_SUM), and the tables of the circle's points
        // around a root, built when first needed: mean_tables[(d', q, n)][k]
        let radius = |l: f64| mean_radius * (1.0 / lay.t_max).min(2.0 / l);
        let small = |r1: &Rule, m: usize, r2: &Rule, n: usize, l: f64| {
            let sum = (r1.z[m] + r2.z[n]).norm();
            r1.moving && r2.moving && sum * lay.t_max < SMALL_SUM && sum < 0.5 * radius(l)
        };
        let mean_nodes = |z: C64, l: f64| -> Vec<C64> {
            let rho = radius(l);
            let mut v: Vec<C64> = (0..n_mean)
                .map(|k| {
                    let theta = std::f64::consts::PI * (2 * k + 1) as f64 / n_mean as f64;
                    z + C64::from_polar(rho, theta)
                })
                .collect();
            // around a real root, points k and N−1−k are exact conjugates (their tables are
            // conjugated below)
            if z.im == 0.0 {
                for k in n_mean.div_ceil(2)..n_mean {
                    v[k] = v[n_mean - 1 - k].conj();
                }
            }
            v
        };
        let mut mean_tables: std::collections::BTreeMap<(usize, usize, usize), Vec<Table>> =
            std::collections::BTreeMap::new();
        // rank-one terms of those circle points as column nodes: ((force, d'-node, k), f)
        let mut mean_cols: Vec<((usize, usize, usize), Vec<C64>)> = Vec::new();
        for d in 0..lay.n_outputs {
            if lay.rows_of[d].is_empty() {
                continue;
            }
            for d2 in 0..lay.n_outputs {
                if lay.cols_of[d2].is_empty() || (lay.symmetric && d2 < d) {
                    continue;
                }
                let (r1, r2) = (&self.rules[d], &self.rules[d2]);
                let (m_range, n_range, fold) = fold_ranges(r1, r2);
                tc.iter_mut().for_each(|v| *v = zero);
                tr.iter_mut().for_each(|v| *v = zero);
                cols.clear();
                rows.clear();
                mean_cols.clear();
                for n in n_range.clone() {
                    if r2.conj_of[n].is_none() {
                        cols.push((n, vec![zero; nu]));
                    }
                }
                for m in m_range.clone() {
                    rows.push((m, vec![zero; nu]));
                }
                for q in 0..nq {
                    let ss = p.sensitivity(d, q) * p.sensitivity(d2, q);
                    let c = 0.5 * SQRT_PI * p.lengthscale()[q];
                    let t1 = &self.tables[d * nq + q];
                    let t2 = &self.tables[d2 * nq + q];
                    let lq = p.lengthscale()[q];
                    let coef = |m: usize, n: usize| {
                        if small(r1, m, r2, n, lq) {
                            zero
                        } else {
                            (fold * ss * c) * r1.w[m] * r2.w[n] / (r1.z[m] + r2.z[n])
                        }
                    };
                    // the small-sum pairs: the mean over the circle's points z'_k around z_n,
                    // each a pair (m, k) with weight w_n / N, the same four terms as any pair
                    for m in m_range.clone() {
                        for n in n_range.clone() {
                            if !small(r1, m, r2, n, lq) {
                                continue;
                            }
                            let vz = mean_nodes(r2.z[n], lq);
                            let vt = mean_tables.entry((d2, q, n)).or_insert_with(|| {
                                let l = p.lengthscale()[q];
                                // around a real root the points k and N−1−k are conjugates,
                                // and so are their tables (every table is real on the real
                                // axis): half the Faddeeva evaluations
                                let real = r2.z[n].im == 0.0;
                                let mut ts: Vec<Table> = Vec::with_capacity(vz.len());
                                for (k, &z) in vz.iter().enumerate() {
                                    let t = if real && 2 * k >= vz.len() {
                                        ts[vz.len() - 1 - k].conj()
                                    } else {
                                        Table::build(z, l, lay, false, false)
                                    };
                                    ts.push(t);
                                }
                                ts
                            });
                            let tm = &t1[m];
                            let w = (fold * ss * c) * r1.w[m] * r2.w[n] / n_mean as f64;
                            let row_acc =
                                &mut rows.iter_mut().find(|r| r.0 == m).expect("row node").1;
                            for (kk, (tk, &zk)) in vt.iter().zip(&vz).enumerate() {
                                let ck = w / (r1.z[m] + zk);
                                for (v, &t) in tc.iter_mut().zip(&tk.td) {
                                    *v += ck * t;
                                }
                                for (v, &t) in tr.iter_mut().zip(&tm.td) {
                                    *v += ck * t;
                                }
                                for (y, a) in row_acc.iter_mut().enumerate() {
                                    *a += ck * (tm.eb[y] + tk.b[y]);
                                }
                                let f: Vec<C64> =
                                    (0..nu).map(|x| ck * (tk.eb[x] + tm.b[x])).collect();
                                // the circle (so e) depends on the force through ρ(l)
                                match mean_cols.iter_mut().find(|c| c.0 == (q, n, kk)) {
                                    Some(c) => c.1.iter_mut().zip(&f).for_each(|(a, b)| *a += b),
                                    None => mean_cols.push(((q, n, kk), f)),
                                }
                            }
                        }
                    }
                    let col_sums =
                        node_sums(n_range.clone(), m_range.clone(), t2, t1, nu, |n, m| {
                            coef(m, n)
                        });
                    for ((tn, gamma, rn), n) in col_sums.into_iter().zip(n_range.clone()) {
                        for (v, &t) in tc.iter_mut().zip(&tn.td) {
                            *v += gamma * t;
                        }
                        let (own, conj) = match r2.conj_of[n] {
                            Some(src) => (src, true),
                            None => (n, false),
                        };
                        let acc = &mut cols.iter_mut().find(|c| c.0 == own).expect("own node").1;
                        for (x, a) in acc.iter_mut().enumerate() {
                            let f = gamma * tn.eb[x] + rn[x];
                            *a += if conj { f.conj() } else { f };
                        }
                    }
                    let row_sums = node_sums(m_range.clone(), n_range.clone(), t1, t2, nu, coef);
                    for ((tm, delta, pm), (_, acc)) in row_sums.into_iter().zip(rows.iter_mut()) {
                        for (v, &t) in tr.iter_mut().zip(&tm.td) {
                            *v += delta * t;
                        }
                        for (y, a) in acc.iter_mut().enumerate() {
                            *a += delta * tm.eb[y] + pm[y];
                        }
                    }
                }
                let (e1, e2) = (&self.tables[d * nq], &self.tables[d2 * nq]);
                let re = |a: C64, b: C64| a.re * b.re - a.im * b.im;
                // the block on the distinct times
                for x in 0..nu {
                    let row = &mut blk[x * nu..(x + 1) * nu];
                    for (y, v) in row.iter_mut().enumerate() {
                        *v = tc[lay.diff_idx[x * nu + y] as usize].re
                            + tr[lay.diff_idx[y * nu + x] as usize].re;
                    }
                    for (n, f) in &cols {
                        let (fx, e) = (f[x], &e2[*n].eg);
                        for (v, &ey) in row.iter_mut().zip(e) {
                            *v -= re(fx, ey);
                        }
                    }
                    for ((q, n, kk), f) in &mean_cols {
                        let fx = f[x];
                        let e = &mean_tables[&(d2, *q, *n)][*kk].eg;
                        for (v, &ey) in row.iter_mut().zip(e) {
                            *v -= re(fx, ey);
                        }
                    }
                    for (m, f) in &rows {
                        let ex = e1[*m].eg[x];
                        for (v, &fy) in row.iter_mut().zip(f) {
                            *v -= re(ex, fy);
                        }
                    }
                }
                for &i in &lay.rows_of[d] {
                    let x = lay.row_u[i];
                    if lay.u[x] == 0.0 {
                        continue;
                    }
                    for &j in &lay.cols_of[d2] {
                        if lay.symmetric && d2 == d && j < i {
                            continue;
                        }
                        let y = lay.col_u[j];
                        if lay.u[y] == 0.0 {
                            continue;
                        }
                        let v = blk[x * nu + y];
                        k[(i, j)] = v;
                        if lay.symmetric {
                            k[(j, i)] = v;
                        }
                    }
                }
            }
        }
        k
    }

    /// The contraction `g_p = Σ_ij W_ij ∂K_ij/∂θ_p` for every LFM parameter `p` (in the
    /// order of [`LfmParams::to_vec`]) without forming the derivative matrices.
    ///
    /// # Panics
    /// If the evaluation was built with `grads = false` or `w` has the wrong shape.
    pub fn contract(&self, w: MatRef<'_, f64>) -> Vec<f64> {
        assert!(self.grads, "KernelEval::contract needs grads = true");
        let lay = self.layout;
        assert!(w.nrows() == lay.n_rows() && w.ncols() == lay.n_cols());
        let p = self.params;
        let nq = p.n_forces();
        let nd = lay.n_outputs;
        let nu = lay.u.len();
        let np = nd * nu;
        // Ω has a row and a column per (output, distinct time): for a layout much sparser than
        // that grid (few outputs per time), gathering it would cost much more memory than W
        if np * np > 16 * lay.n_rows() * lay.n_cols() {
            return self.contract_blockwise(w);
        }
        let u = &lay.u;
        let zero = C64::new(0.0, 0.0);
        let mut g = vec![0.0; p.n_params()];
        // The contraction is linear in the entries, and the kernel is a symmetric function of
        // its two points. So gather W on the points (output, distinct time) and symmetrise:
        // Ω[(d,x)][(d',y)] = ½ Σ (W_ij + W_ji) over the entries at those points (entries at
        // time zero, where K is identically zero, left out). Then the block (d', d) contributes
        // what the block (d, d') does, and only d ≤ d' is summed.
        let point = |u_idx: usize, d: usize| (u[u_idx] != 0.0).then_some(d * nu + u_idx);
        let rows: Vec<Option<usize>> = lay
            .row_u
            .iter()
            .zip(&lay.row_out)
            .map(|(&x, &d)| point(x, d))
            .collect();
        let mut om = vec![0.0; np * np]; // column-major gather of W, then symmetrised
        for (j, (&uj, &dj)) in lay.col_u.iter().zip(&lay.col_out).enumerate() {
            let Some(c) = point(uj, dj) else { continue };
            let dst = &mut om[c * np..(c + 1) * np];
            for (&r, &v) in rows.iter().zip(w.col(j).iter()) {
                if let Some(r) = r {
                    dst[r] += v;
                }
            }
        }
        for r in 0..np {
            for c in 0..r {
                let v = 0.5 * (om[r * np + c] + om[c * np + r]);
                om[r * np + c] = v;
                om[c * np + r] = v;
            }
        }
        // Ω per block on the distinct differences: od[(d·D + d')·n∆ + k] = Σ Ω_dd'[x][y] over
        // u[y] − u[x] = diffs[k]. The difference part of every A table is summed against it.
        let ndf = lay.diffs.len();
        let mut od = vec![0.0; nd * nd * ndf];
        let mut used = vec![false; nd * nd];
        for d in 0..nd {
            for d2 in 0..nd {
                let dst = &mut od[(d * nd + d2) * ndf..(d * nd + d2 + 1) * ndf];
                for x in 0..nu {
                    let row = &om[(d * nu + x) * np + d2 * nu..(d * nu + x) * np + (d2 + 1) * nu];
                    for (y, &o) in row.iter().enumerate() {
                        if o != 0.0 {
                            dst[lay.diff_idx[x * nu + y] as usize] += o;
                            used[d * nd + d2] = true;
                        }
                    }
                }
            }
        }
        // Per node (output d', force q, root n) the products of Ω with its per-time tables,
        // over every point: Ω b, Ω ∂_l b, Ω e, and when the node moves Ω ∂_g b, Ω (u∘e).
        // One matrix product per output d' serves every node of d' at once.
        let zs: Vec<ZCols> = (0..nd)
            .map(|d2| {
                ZCols::new(
                    &om,
                    np,
                    nu,
                    d2,
                    &self.rules[d2],
                    &self.tables[d2 * nq..(d2 + 1) * nq],
                    u,
                )
            })
            .collect();
        // ⟨Ω_rc, A⟩, ⟨Ω_rc, ∂_l A⟩, ⟨Ω_rc, ∂_g A⟩ for node n of output c at force q: the
        // difference part of A against the block's difference sums, the rank-one parts
        // through Ω e and Ω (u∘e) on block r.
        let a_sums = |r: usize, c: usize, q: usize, n: usize| {
            let t = &self.tables[c * nq + q][n];
            let z = &zs[c];
            let odb = &od[(r * nd + c) * ndf..(r * nd + c + 1) * ndf];
            let ze = z.col(q, n, KE, r);
            let (mut a, mut al, mut ag) = (zero, zero, zero);
            for (k, &o) in odb.iter().enumerate() {
                a += o * t.td[k];
                al += o * t.tdl[k];
            }
            a -= ze.dot(&t.eb);
            al += ze.dot(&t.ebl);
            if z.moving {
                for (k, &o) in odb.iter().enumerate() {
                    ag += o * t.tdg[k];
                }
                ag += z.col(q, n, KUE, r).dot(&t.eb) - ze.dot(&t.ebg);
            }
            (a, al, ag)
        };
        for d in 0..nd {
            if self.tables[d * nq].is_empty() {
                continue;
            }
            for d2 in d..nd {
                if self.tables[d2 * nq].is_empty() || !(used[d * nd + d2] || used[d2 * nd + d]) {
                    continue;
                }
                let mult = if d == d2 { 1.0 } else { 2.0 };
                let (r1, r2) = (&self.rules[d], &self.rules[d2]);
                let (m_range, n_range, fold) = fold_ranges(r1, r2);
                for q in 0..nq {
                    let l = p.lengthscale()[q];
                    let c = 0.5 * SQRT_PI * l;
                    let t1 = &self.tables[d * nq + q];
                    let mut cols: Vec<(C64, C64, C64)> = Vec::with_capacity(n_range.len());
                    for n in n_range.clone() {
                        let v = match r2.conj_of[n] {
                            Some(src) if n_range.contains(&src) => {
                                let (a, al, ag) = cols[src - n_range.start];
                                (a.conj(), al.conj(), ag.conj())
                            }
                            _ => a_sums(d, d2, q, n),
                        };
                        cols.push(v);
                    }
                    let mut acc = PairSums::default();
                    for m in m_range.clone() {
                        let tm = &t1[m];
                        // ⟨Ωᵀ, A_m⟩ = ⟨Ω_{d'd}, A_m⟩ (Ω is symmetric)
                        let (beta, beta_l, beta_g) = a_sums(d2, d, q, m);
                        for (&(ca, cal, cag), n) in cols.iter().zip(n_range.clone()) {
                            let z2 = &zs[d2];
                            let (zb, zbl, ze) = (
                                z2.col(q, n, KB, d),
                                z2.col(q, n, KBL, d),
                                z2.col(q, n, KE, d),
                            );
                            let s_phi = ca + beta - zb.dot(&tm.eg) - ze.dot(&tm.b);
                            let s_phil = cal + beta_l - zbl.dot(&tm.eg) - ze.dot(&tm.bl);
                            let s_psi1 = if r1.moving {
                                beta_g + zb.dot(&tm.ueg) - ze.dot(&tm.bg)
                            } else {
                                zero
                            };
                            let s_psi2 = if r2.moving {
                                cag + z2.col(q, n, KUE, d).dot(&tm.b)
                                    - z2.col(q, n, KBG, d).dot(&tm.eg)
                            } else {
                                zero
                            };
                            acc.add(r1, m, r2, n, c, l, [s_phi, s_phil, s_psi1, s_psi2]);
                        }
                    }
                    acc.apply(&mut g, p, d, d2, q, fold * mult);
                }
            }
        }
        g
    }

    /// [`KernelEval::contract`] block by block on the full tables (the previous
    /// implementation, kept as an independent check and for benchmarks).
    #[doc(hidden)]
    pub fn contract_blockwise(&self, w: MatRef<'_, f64>) -> Vec<f64> {
        assert!(self.grads, "KernelEval::contract needs grads = true");
        if !self.full {
            return self.with_full_tables().contract_blockwise(w);
        }
        let lay = self.layout;
        assert!(w.nrows() == lay.n_rows() && w.ncols() == lay.n_cols());
        let p = self.params;
        let nq = p.n_forces();
        let nu = lay.u.len();
        let mut g = vec![0.0; p.n_params()];
        // The contraction is linear in the entries. Within a block of outputs (d, d2) gather
        // the weights on the distinct times, Ω[x][y] = Σ W_ij over the block's entries at
        // (u[x], u[y]) (all of W, both triangles). Every weighted sum the gradient needs is then
        // an inner product of Ω with a table (`⟨Ω, A_n⟩`, per node) or a bilinear form
        // `fᵀ Ω h` of two per-time tables: per node, the products `Ω h` cost one pass over Ω,
        // and per node pair only dot products over the times remain.
        let zero = C64::new(0.0, 0.0);
        let mut omega = vec![0.0; nu * nu];
        let u = &lay.u;
        for d in 0..lay.n_outputs {
            if lay.rows_of[d].is_empty() {
                continue;
            }
            for d2 in 0..lay.n_outputs {
                if lay.cols_of[d2].is_empty() {
                    continue;
                }
                omega.iter_mut().for_each(|v| *v = 0.0);
                let mut any = false;
                for &i in &lay.rows_of[d] {
                    if lay.row_time(i) == 0.0 {
                        continue;
                    }
                    let x = lay.row_u[i];
                    for &j in &lay.cols_of[d2] {
                        if lay.col_time(j) == 0.0 {
                            continue;
                        }
                        omega[x * nu + lay.col_u[j]] += w[(i, j)];
                        any = true;
                    }
                }
                if !any {
                    continue;
                }
                let (r1, r2) = (&self.rules[d], &self.rules[d2]);
                let (m_range, n_range, fold) = fold_ranges(r1, r2);
                for q in 0..nq {
                    let l = p.lengthscale()[q];
                    let c = 0.5 * SQRT_PI * l;
                    let t1 = &self.tables[d * nq + q];
                    let t2 = &self.tables[d2 * nq + q];
                    // per column node n: ⟨Ω, A_n⟩, ⟨Ω, ∂_l A_n⟩, ⟨Ω, ∂_g A_n⟩ and the products
                    // Ω b_n, Ω ∂_l b_n, Ω ∂_g b_n, Ω e_n, Ω (u∘e_n)
                    // (Ω is real, so a node that is the conjugate of another gets the conjugate
                    // sums)
                    let mut cols: Vec<ColSums> = Vec::with_capacity(n_range.len());
                    for n in n_range.clone() {
                        let sums = match r2.conj_of[n] {
                            Some(src) if n_range.contains(&src) => cols[src - n_range.start].conj(),
                            _ => ColSums::new(&omega, &t2[n], u, r2.moving),
                        };
                        cols.push(sums);
                    }
                    let mut acc = PairSums::default();
                    for m in m_range.clone() {
                        let tm = &t1[m];
                        // ⟨Ωᵀ, A_m⟩, ⟨Ωᵀ, ∂_l A_m⟩, ⟨Ωᵀ, ∂_g A_m⟩ (A_m[y][x] against Ω[x][y])
                        let (mut beta, mut beta_l, mut beta_g) = (zero, zero, zero);
                        for x in 0..nu {
                            let orow = &omega[x * nu..(x + 1) * nu];
                            for (y, &o) in orow.iter().enumerate() {
                                if o == 0.0 {
                                    continue;
                                }
                                let k = y * nu + x;
                                beta += o * tm.a[k];
                                beta_l += o * tm.al[k];
                                if r1.moving {
                                    beta_g += o * tm.ag[k];
                                }
                            }
                        }
                        for (cs_n, n) in cols.iter().zip(n_range.clone()) {
                            let dot = |f: &[C64], h: &[C64]| -> C64 {
                                f.iter().zip(h).fold(zero, |acc, (a, b)| acc + a * b)
                            };
                            let s_phi = cs_n.a + beta - dot(&tm.eg, &cs_n.b) - dot(&tm.b, &cs_n.e);
                            let s_phil =
                                cs_n.al + beta_l - dot(&tm.eg, &cs_n.bl) - dot(&tm.bl, &cs_n.e);
                            let s_psi1 = if r1.moving {
                                let ue = u
                                    .iter()
                                    .zip(&tm.eg)
                                    .zip(&cs_n.b)
                                    .fold(zero, |acc, ((&ux, &e), &b)| acc + ux * e * b);
                                beta_g + ue - dot(&tm.bg, &cs_n.e)
                            } else {
                                zero
                            };
                            let s_psi2 = if r2.moving {
                                cs_n.ag + dot(&tm.b, &cs_n.ue) - dot(&tm.eg, &cs_n.bg)
                            } else {
                                zero
                            };
                            acc.add(r1, m, r2, n, c, l, [s_phi, s_phil, s_psi1, s_psi2]);
                        }
                    }
                    acc.apply(&mut g, p, d, d2, q, fold);
                }
            }
        }
        g
    }

    /// The derivative matrices `∂K/∂θ_p`, one per LFM parameter in the order of
    /// [`LfmParams::to_vec`]. Costs memory `n_params · n_rows · n_cols`; use
    /// [`KernelEval::contract`] in optimisation.
    ///
    /// # Panics
    /// If the evaluation was built with `grads = false`.
    pub fn jacobian(&self) -> Vec<Mat<f64>> {
        assert!(self.grads, "KernelEval::jacobian needs grads = true");
        if !self.full {
            return self.with_full_tables().jacobian();
        }
        let (nr, nc) = (self.layout.n_rows(), self.layout.n_cols());
        struct J {
            j: Vec<Mat<f64>>,
            sym: bool,
        }
        impl Sink for J {
            fn entry(&mut self, i: usize, j: usize, _: f64, grads: &[(usize, f64)]) {
                for &(p, v) in grads {
                    self.j[p][(i, j)] += v;
                    if self.sym && i != j {
                        self.j[p][(j, i)] += v;
                    }
                }
            }
        }
        let mut s = J {
            j: (0..self.params.n_params())
                .map(|_| Mat::zeros(nr, nc))
                .collect(),
            sym: self.layout.symmetric,
        };
        self.assemble(&mut s, true);
        s.j
    }

    fn assemble<S: Sink>(&self, sink: &mut S, grads: bool) {
        let p = self.params;
        let lay = self.layout;
        let nq = p.n_forces();
        let nu = lay.u.len();
        let mut local: Vec<(usize, f64)> = Vec::with_capacity(4 + 3 * nq);
        // Per-pair constants: (m, n, 1/(z+z'), w w', fold factor).
        struct Pair {
            m: usize,
            n: usize,
            inv_s: C64,
            ww: C64,
        }
        for d in 0..lay.n_outputs {
            if lay.rows_of[d].is_empty() {
                continue;
            }
            for d2 in 0..lay.n_outputs {
                if lay.cols_of[d2].is_empty() {
                    continue;
                }
                let (r1, r2) = (&self.rules[d], &self.rules[d2]);
                let (m_range, n_range, fold) = fold_ranges(r1, r2);
                let mut pairs = Vec::with_capacity(m_range.len() * n_range.len());
                for m in m_range.clone() {
                    for n in n_range.clone() {
                        let s = r1.z[m] + r2.z[n];
                        pairs.push(Pair {
                            m,
                            n,
                            inv_s: 1.0 / s,
                            ww: r1.w[m] * r2.w[n],
                        });
                    }
                }
                let (ib, ic) = (p.index_spring(d), p.index_damper(d));
                let (ib2, ic2) = (p.index_spring(d2), p.index_damper(d2));
                for &i in &lay.rows_of[d] {
                    let ti = lay.row_time(i);
                    let x = lay.row_u[i];
                    for &j in &lay.cols_of[d2] {
                        if lay.symmetric && j < i {
                            continue;
                        }
                        let tj = lay.col_time(j);
                        if ti == 0.0 || tj == 0.0 {
                            sink.entry(i, j, 0.0, &[]);
                            continue;
                        }
                        let y = lay.col_u[j];
                        let kxy = x * nu + y;
                        let kyx = y * nu + x;
                        let mut value = 0.0;
                        local.clear();
                        for q in 0..nq {
                            let l = p.lengthscale()[q];
                            let c = 0.5 * SQRT_PI * l;
                            let t1 = &self.tables[d * nq + q];
                            let t2 = &self.tables[d2 * nq + q];
                            let mut val = C64::new(0.0, 0.0);
                            let (mut dl, mut db1, mut dc1, mut db2, mut dc2) =
                                (val, val, val, val, val);
                            for pr in &pairs {
                                let tm = &t1[pr.m];
                                let tn = &t2[pr.n];
                                let phi =
                                    tn.a[kxy] + tm.a[kyx] - tm.eg[x] * tn.b[y] - tn.eg[y] * tm.b[x];
                                let cs = c * pr.inv_s;
                                let h = cs * phi;
                                val += pr.ww * h;
                                if grads {
                                    let phil = tn.al[kxy] + tm.al[kyx]
                                        - tm.eg[x] * tn.bl[y]
                                        - tn.eg[y] * tm.bl[x];
                                    dl += pr.ww * (h / l + cs * phil);
                                    let (m, n) = (pr.m, pr.n);
                                    let w2 = r2.w[n];
                                    let w1 = r1.w[m];
                                    if r1.moving {
                                        let hz = -h * pr.inv_s
                                            + cs * (tm.ag[kyx] + ti * tm.eg[x] * tn.b[y]
                                                - tn.eg[y] * tm.bg[x]);
                                        db1 += (r1.wb[m] * h + w1 * r1.zb[m] * hz) * w2;
                                        dc1 += (r1.wc[m] * h + w1 * r1.zc[m] * hz) * w2;
                                    } else {
                                        db1 += r1.wb[m] * w2 * h;
                                        dc1 += r1.wc[m] * w2 * h;
                                    }
                                    if r2.moving {
                                        let hz2 = -h * pr.inv_s
                                            + cs * (tn.ag[kxy] + tj * tn.eg[y] * tm.b[x]
                                                - tm.eg[x] * tn.bg[y]);
                                        db2 += w1 * (r2.wb[n] * h + w2 * r2.zb[n] * hz2);
                                        dc2 += w1 * (r2.wc[n] * h + w2 * r2.zc[n] * hz2);
                                    } else {
                                        db2 += w1 * r2.wb[n] * h;
                                        dc2 += w1 * r2.wc[n] * h;
                                    }
                                }
                            }
                            let k0 = fold * val.re;
                            let (s1, s2) = (p.sensitivity(d, q), p.sensitivity(d2, q));
                            let ss = s1 * s2;
                            value += ss * k0;
                            if grads {
                                local.push((p.index_sensitivity(d, q), s2 * k0));
                                local.push((p.index_sensitivity(d2, q), s1 * k0));
                                local.push((p.index_lengthscale(q), ss * fold * dl.re));
                                local.push((ib, ss * fold * db1.re));
                                local.push((ic, ss * fold * dc1.re));
                                local.push((ib2, ss * fold * db2.re));
                                local.push((ic2, ss * fold * dc2.re));
                            }
                        }
                        sink.entry(i, j, value, &local);
                    }
                }
            }
        }
    }
}

/// The noise-free covariance `K_ff` between the points `(t[i], outputs_t[i])` and
/// `(tp[j], outputs_tp[j])`. When both lists are the same points the result is symmetric to
/// the last bit.
///
/// # Errors
/// As [`Layout::new`].
///
/// # Examples
/// ```
/// use lfm_kernel::{kff, LfmParams};
/// // critically damped (C² = 4B): exact, no NaN
/// let p = LfmParams::new(vec![1.0], vec![2.0], vec![vec![1.0]], vec![1.0])?;
/// let k = kff(&p, &[0.0, 1.0, 2.0], &[0, 0, 0], &[1.0, 2.0], &[0, 0])?;
/// assert_eq!((k.nrows(), k.ncols()), (3, 2));
/// assert_eq!(k[(0, 0)], 0.0); // zero initial conditions
/// assert!(k[(1, 0)] > 0.0 && k[(2, 1)].is_finite());
/// # Ok::<(), lfm_kernel::KernelError>(())
/// ```
pub fn kff(
    params: &LfmParams,
    t: &[f64],
    outputs_t: &[usize],
    tp: &[f64],
    outputs_tp: &[usize],
) -> Result<Mat<f64>, KernelError> {
    // The same points on both sides: compute one triangle and mirror it (exact symmetry).
    let layout = if t == tp && outputs_t == outputs_tp {
        Layout::symmetric(params.n_outputs(), t, outputs_t)?
    } else {
        Layout::new(params.n_outputs(), t, outputs_t, tp, outputs_tp)?
    };
    Ok(KernelEval::new(params, &layout, false)?.matrix())
}

/// `K_ff` on the time-major interleaved grid of all outputs at `times` (`SD × SD`, symmetric to
/// the last bit).
///
/// # Errors
/// As [`Layout::new`].
pub fn kff_grid(params: &LfmParams, times: &[f64]) -> Result<Mat<f64>, KernelError> {
    let layout = Layout::grid(params.n_outputs(), times)?;
    Ok(KernelEval::new(params, &layout, false)?.matrix())
}

/// `K_yy = K_ff + diag(σ²)` on a symmetric layout (noise added to each point's own output).
///
/// # Errors
/// [`KernelError::ShapeMismatch`] if the layout is not symmetric (noise belongs on a diagonal)
/// or the noise has the wrong number of outputs.
pub fn kyy(params: &LfmParams, noise: &NoiseVar, layout: &Layout) -> Result<Mat<f64>, KernelError> {
    if noise.len() != params.n_outputs() {
        return Err(KernelError::ShapeMismatch {
            name: "noise_var",
            expected: params.n_outputs(),
            found: noise.len(),
        });
    }
    if !layout.symmetric {
        return Err(KernelError::ShapeMismatch {
            name: "layout (K_yy needs a symmetric layout)",
            expected: layout.n_rows(),
            found: layout.n_cols(),
        });
    }
    let mut k = KernelEval::new(params, layout, false)?.matrix();
    add_noise(&mut k, noise, layout);
    Ok(k)
}

/// Adds `σ²_{d_i}` to each diagonal entry `(i, i)` of a symmetric-layout matrix.
pub(crate) fn add_noise(k: &mut Mat<f64>, noise: &NoiseVar, layout: &Layout) {
    for (i, &d) in layout.row_out.iter().enumerate() {
        k[(i, i)] += noise.as_slice()[d];
    }
}

/// `∂ tr(W K_yy)/∂σ²_d = Σ_{i: d_i = d} W_ii` for every output `d`.
pub fn noise_contract(w: MatRef<'_, f64>, layout: &Layout) -> Vec<f64> {
    let mut g = vec![0.0; layout.n_outputs];
    for (i, &d) in layout.row_out.iter().enumerate() {
        g[d] += w[(i, i)];
    }
    g
}

/// `K_yy` on the time-major interleaved grid at `times`.
///
/// # Errors
/// As [`kyy`].
pub fn kyy_grid(
    params: &LfmParams,
    noise: &NoiseVar,
    times: &[f64],
) -> Result<Mat<f64>, KernelError> {
    let layout = Layout::grid(params.n_outputs(), times)?;
    kyy(params, noise, &layout)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contour_and_explicit_rules_agree_on_an_exponential() {
        // F = e^{−gs}: the divided difference at (g1, g2) has the closed form. |δ| = 0.1 is
        // just inside the switch (0.2 r, r = 0.5025), where the contour rule is least accurate
        // and the explicit one most.
        let (b, c) = (1.0_f64, 2.01_f64);
        let s = 1.7;
        let t_max = 1.0_f64;
        let a = 0.5 * c;
        let d2 = 0.25 * c.mul_add(c, -4.0 * b);
        let ex = Rule::explicit(a, b, d2);
        let co = Rule::contour(a, b, c, d2, (1.0 / t_max).min(0.5 * a));
        let f = |z: C64| (-z * s).exp();
        let sum = |r: &Rule| r.z.iter().zip(&r.w).map(|(&z, &w)| w * f(z)).sum::<C64>();
        let (e, k) = (sum(&ex), sum(&co));
        assert!((e - k).norm() < 1e-14 * e.norm(), "{e} vs {k}");
        // derivative weights: d/dB of F[g1,g2]
        let dsum = |r: &Rule| {
            r.z.iter()
                .enumerate()
                .map(|(m, &z)| r.wb[m] * f(z) + r.w[m] * r.zb[m] * (-s * f(z)))
                .sum::<C64>()
        };
        let (de, dk) = (dsum(&ex), dsum(&co));
        assert!((de - dk).norm() < 1e-12 * de.norm(), "{de} vs {dk}");
    }

    /// The entries as the per-node-pair sum of [`KernelEval::jacobian`]'s path computes them.
    fn per_pair_values(ev: &KernelEval<'_>) -> Mat<f64> {
        struct V(Mat<f64>, bool);
        impl Sink for V {
            fn entry(&mut self, i: usize, j: usize, v: f64, _: &[(usize, f64)]) {
                self.0[(i, j)] = v;
                if self.1 {
                    self.0[(j, i)] = v;
                }
            }
        }
        let lay = ev.layout;
        let mut s = V(Mat::zeros(lay.n_rows(), lay.n_cols()), lay.symmetric);
        ev.with_full_tables().assemble(&mut s, false);
        s.0
    }

    /// `max |a − b|` over the entries, relative to the largest `|b|`.
    fn max_difference_of_max(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
        let (mut diff, mut scale) = (0.0_f64, 0.0_f64);
        for i in 0..b.nrows() {
            for j in 0..b.ncols() {
                diff = diff.max((a[(i, j)] - b[(i, j)]).abs());
                scale = scale.max(b[(i, j)].abs());
            }
        }
        diff / scale
    }

    #[test]
    fn the_factored_matrix_equals_the_per_pair_sum_in_every_regime() {
        // under-damped, over-damped, near-critical (contour rule) and critical outputs, on a
        // grid and on a cross layout
        let p = regime_params();
        let times: Vec<f64> = (0..9).map(|i| 0.25 * i as f64).collect();
        let other: Vec<f64> = (0..6).map(|i| 0.1 + 0.37 * i as f64).collect();
        for layout in [
            Layout::grid(5, &times).unwrap(),
            Layout::grid_cross(5, &times, &other).unwrap(),
        ] {
            let ev = KernelEval::new(&p, &layout, false).unwrap();
            let worst = max_difference_of_max(&ev.matrix(), &per_pair_values(&ev));
            assert!(worst <= 1e-14, "{worst:e} of the largest entry");
        }
    }

    /// The parameters of the regime test: under-damped, over-damped, near-critical (contour
    /// rule) and critical outputs, two forces.
    fn regime_params() -> LfmParams {
        let b = vec![2.0, 4.5, 8.0, 1.0, 3.0];
        let c = vec![
            1.0,
            2.0 * (4.5f64 * (1.0 + 1e-9)).sqrt(),
            9.0,
            2.0,
            2.0 * (3.0f64 * (1.0 - 1e-3)).sqrt(),
        ];
        let sens: Vec<Vec<f64>> = (0..5)
            .map(|k| {
                vec![
                    ((k * 2) as f64 * 0.9).sin(),
                    ((k * 2 + 1) as f64 * 0.9).cos(),
                ]
            })
            .collect();
        LfmParams::new(b, c, sens, vec![0.8, 2.5]).unwrap()
    }

    #[test]
    fn the_point_wise_contraction_equals_the_block_wise_one_in_every_regime() {
        let p = regime_params();
        let times: Vec<f64> = (0..9).map(|i| 0.25 * i as f64).collect();
        let other: Vec<f64> = (0..6).map(|i| 0.1 + 0.37 * i as f64).collect();
        // a layout with outputs observed at different times, one output absent
        let (t_mixed, o_mixed): (Vec<f64>, Vec<usize>) = (0..14)
            .map(|i| (0.3 * (i / 2) as f64, [0, 2, 3, 4][i % 4]))
            .unzip();
        for layout in [
            Layout::grid(5, &times).unwrap(),
            Layout::grid_cross(5, &times, &other).unwrap(),
            Layout::symmetric(5, &t_mixed, &o_mixed).unwrap(),
        ] {
            let ev = KernelEval::new(&p, &layout, true).unwrap();
            // a weight matrix that is not symmetric
            let w = Mat::<f64>::from_fn(layout.n_rows(), layout.n_cols(), |i, j| {
                ((i * 7 + j * 3) as f64 * 0.37).sin() + 0.1 * i as f64
            });
            let (fast, slow) = (ev.contract(w.as_ref()), ev.contract_blockwise(w.as_ref()));
            for (k, (a, b)) in fast.iter().zip(&slow).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
                    "parameter {k}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn pairs_with_a_small_root_sum_agree_with_the_closed_form_in_every_layout() {
        // Two strongly over-damped outputs (slow roots 1e-3 and 2e-3: every slow–slow pair,
        // within and across outputs, has a small sum), a lightly damped one (its root and its
        // conjugate sum to 2e-4) and a regular one; two forces, one with l > 2 t_max (where the
        // circle is narrower) — the mean-over-a-circle path against the per-pair closed form,
        // which is accurate to ~1e-12 here: a wrong weight or a missing term would be O(1).
        // (the third force, l = 900, makes the circle so narrow, ρ = 1/900, that the slow
        // pairs qualify for the other forces only)
        let p = LfmParams::new(
            vec![1.0, 2.0, 4.0, 3.0],
            vec![1e3, 1e3, 2e-4, 1.0],
            vec![
                vec![1.0, 0.5, 0.2],
                vec![-0.7, 1.2, -0.4],
                vec![0.4, -0.3, 0.6],
                vec![0.9, 0.8, 0.1],
            ],
            vec![0.6, 7.0, 900.0],
        )
        .unwrap();
        let times: Vec<f64> = (1..=6).map(|i| 0.5 * i as f64).collect();
        let other: Vec<f64> = (0..4).map(|i| 0.2 + 0.7 * i as f64).collect();
        // outputs at different times, output 1 absent
        let (t_mixed, o_mixed): (Vec<f64>, Vec<usize>) = (0..12)
            .map(|i| (0.25 * (1 + i / 2) as f64, [0, 2, 3][i % 3]))
            .unzip();
        for layout in [
            Layout::grid(4, &times).unwrap(),
            Layout::grid_cross(4, &times, &other).unwrap(),
            Layout::symmetric(4, &t_mixed, &o_mixed).unwrap(),
        ] {
            let ev = KernelEval::new(&p, &layout, false).unwrap();
            let worst = max_difference_of_max(&ev.matrix(), &per_pair_values(&ev));
            assert!(worst <= 1e-10, "{worst:e}");
        }
    }

    #[test]
    fn the_circle_rule_has_converged_in_every_small_sum_regime() {
        // strongly over-damped (slow root pairs) and lightly damped (a root with its
        // conjugate) outputs, root sums |s|·t_max from 1e-5 to 0.05, lengthscales from
        // t_max/20 to 5 t_max: the matrix with the production circle (MEAN_NODES points)
        // against 32 points on a narrower circle (radius 0.4), two independent quadratures
        // of the same mean. Fewer points (8) would be off by ~1e-8.
        let times: Vec<f64> = (0..20).map(|i| 0.1 + 5.0 * f64::from(i) / 19.0).collect();
        let layout = Layout::grid(1, &times).unwrap();
        let t_max = 5.1;
        let mut worst = 0.0_f64;
        let mut coarse = 0.0_f64;
        for l_rel in [0.05, 0.2, 1.0, 5.0] {
            for st in [1e-5, 1e-3, 1e-2, 5e-2] {
                let s = st / t_max;
                let (g, c) = (s / 2.0, 10.0);
                for (b, c) in [(g * (c - g), c), (4.0, s)] {
                    let p = LfmParams::new(vec![b], vec![c], vec![vec![1.0]], vec![l_rel * t_max])
                        .unwrap();
                    let ev = KernelEval::new(&p, &layout, false).unwrap();
                    let reference = ev.matrix_with(32, 0.4);
                    worst = worst.max(max_difference_of_max(&ev.matrix(), &reference));
                    coarse = coarse.max(max_difference_of_max(
                        &ev.matrix_with(8, MEAN_RADIUS),
                        &reference,
                    ));
                }
            }
        }
        assert!(worst <= 1e-13, "{worst:e} of the largest entry");
        // the comparison can see a quadrature error
        assert!(coarse > 1e-9, "{coarse:e}");
    }
}
