//! Fixed and tied parameters ([`Constraints`]) and the priors of MAP-EM ([`Prior`]), both
//! addressed by [`ParamPath`]s such as `states[0].sensitivity[1][0]` or `lengthscale`
//! (`docs/model.md`, "Constraints" and "Priors"; `docs/format.md` for their JSON form).
//!
//! Values here are in **model units**, like the states of a model file: a sensitivity is the
//! user's value divided by the input scale `c`, a noise variance by `c²`
//! ([`Constraints::to_model_units`] converts). Springs, dampers and lengthscales do not depend
//! on the data's units.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::emission::{PARAM_MAX, PARAM_MIN};

/// A kind of state parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ParamKind {
    /// Springs `B_d`.
    Spring,
    /// Dampers `C_d`.
    Damper,
    /// Sensitivities `S_{d,q}` (the only kind that may be negative).
    Sensitivity,
    /// Lengthscales `l_q`.
    Lengthscale,
    /// Noise variances `σ²_d`.
    NoiseVar,
}

impl ParamKind {
    const ALL: [ParamKind; 5] = [
        Self::Spring,
        Self::Damper,
        Self::Sensitivity,
        Self::Lengthscale,
        Self::NoiseVar,
    ];

    /// The name in paths and model files (`spring`, `damper`, `sensitivity`, `lengthscale`,
    /// `noise_var`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Spring => "spring",
            Self::Damper => "damper",
            Self::Sensitivity => "sensitivity",
            Self::Lengthscale => "lengthscale",
            Self::NoiseVar => "noise_var",
        }
    }

    /// Whether the parameter must be positive (every kind but sensitivities).
    pub fn is_positive(self) -> bool {
        self != Self::Sensitivity
    }

    /// How the input scale `c` enters: model value = user value / `c^power`.
    pub fn scale_power(self) -> i32 {
        match self {
            Self::Sensitivity => 1,
            Self::NoiseVar => 2,
            _ => 0,
        }
    }

    fn n_indices(self) -> usize {
        if self == Self::Sensitivity { 2 } else { 1 }
    }
}

/// One index of a path: a number or `*` (every value).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Index {
    /// `*`.
    All,
    /// A number.
    At(usize),
}

impl Index {
    fn values(self, n: usize, what: &str) -> Result<Vec<usize>, String> {
        match self {
            Self::All => Ok((0..n).collect()),
            Self::At(i) if i < n => Ok(vec![i]),
            Self::At(i) => Err(format!(
                "{what} index {i} is out of range: the model has {n} {what}{} (0 to {})",
                if n == 1 { "" } else { "s" },
                n.saturating_sub(1)
            )),
        }
    }
}

impl fmt::Display for Index {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::All => f.write_str("*"),
            Self::At(i) => write!(f, "{i}"),
        }
    }
}

/// Names one parameter or a set of them: `states[S].KIND[I]` (sensitivities
/// `states[S].sensitivity[D][Q]`), every index a number or `*`. Parsing also takes short forms:
/// a missing `states[…].` prefix or a missing index means `*`, so `sensitivity` is
/// `states[*].sensitivity[*][*]` and `spring[0]` is `states[*].spring[0]`; `noise` is
/// `noise_var`. [`fmt::Display`] writes the full form.
///
/// ```
/// use lfm_kernel::constraints::{Index, ParamKind, ParamPath};
/// let p: ParamPath = "sensitivity".parse().unwrap();
/// assert_eq!(p.to_string(), "states[*].sensitivity[*][*]");
/// let p: ParamPath = "states[2].spring[0]".parse().unwrap();
/// assert_eq!((p.state, p.kind, p.index[0]), (Index::At(2), ParamKind::Spring, Index::At(0)));
/// assert!("states[0].springs".parse::<ParamPath>().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ParamPath {
    /// The state.
    pub state: Index,
    /// The kind of parameter.
    pub kind: ParamKind,
    /// The output (springs, dampers, noise variances, the row of sensitivities) or force
    /// (lengthscales) index; `index[1]` is the force of a sensitivity (`*` otherwise).
    pub index: [Index; 2],
}

impl ParamPath {
    /// Every parameter of kind `kind` in every state.
    pub fn every(kind: ParamKind) -> Self {
        Self {
            state: Index::All,
            kind,
            index: [Index::All; 2],
        }
    }

    /// The (state, coordinate) pairs the path names in a model of `k` states, `d` outputs
    /// and `q` forces (coordinates in [`coordinate`] order).
    ///
    /// # Errors
    /// An index out of range, as a sentence.
    pub fn expand(&self, k: usize, d: usize, q: usize) -> Result<Vec<(usize, usize)>, String> {
        let states = self.state.values(k, "state")?;
        let coords: Vec<usize> = match self.kind {
            ParamKind::Sensitivity => {
                let rows = self.index[0].values(d, "output")?;
                let cols = self.index[1].values(q, "force")?;
                rows.iter()
                    .flat_map(|&o| cols.iter().map(move |&j| coordinate(d, q, self.kind, o, j)))
                    .collect()
            }
            ParamKind::Lengthscale => self.index[0]
                .values(q, "force")?
                .into_iter()
                .map(|j| coordinate(d, q, self.kind, j, 0))
                .collect(),
            kind => self.index[0]
                .values(d, "output")?
                .into_iter()
                .map(|o| coordinate(d, q, kind, o, 0))
                .collect(),
        };
        Ok(states
            .iter()
            .flat_map(|&s| coords.iter().map(move |&c| (s, c)))
            .collect())
    }
}

/// The position of a parameter in a state's coordinate vector: springs `0..D`, dampers
/// `D..2D`, sensitivities `2D + d·Q + q`, lengthscales `2D + DQ + q`, noise variances
/// `2D + DQ + Q + d` ([`crate::LfmParams::to_vec`] order, then the noise).
pub fn coordinate(d: usize, q: usize, kind: ParamKind, i: usize, j: usize) -> usize {
    match kind {
        ParamKind::Spring => i,
        ParamKind::Damper => d + i,
        ParamKind::Sensitivity => 2 * d + i * q + j,
        ParamKind::Lengthscale => 2 * d + d * q + i,
        ParamKind::NoiseVar => 2 * d + d * q + q + i,
    }
}

/// The kind of coordinate `c` (see [`coordinate`]).
pub fn kind_of(d: usize, q: usize, c: usize) -> ParamKind {
    if c < d {
        ParamKind::Spring
    } else if c < 2 * d {
        ParamKind::Damper
    } else if c < 2 * d + d * q {
        ParamKind::Sensitivity
    } else if c < 2 * d + d * q + q {
        ParamKind::Lengthscale
    } else {
        ParamKind::NoiseVar
    }
}

/// The full path of coordinate `c` of state `s` (see [`coordinate`]).
pub fn path_of(s: usize, d: usize, q: usize, c: usize) -> ParamPath {
    let kind = kind_of(d, q, c);
    let (i, j) = match kind {
        ParamKind::Spring => (c, None),
        ParamKind::Damper => (c - d, None),
        ParamKind::Sensitivity => ((c - 2 * d) / q, Some((c - 2 * d) % q)),
        ParamKind::Lengthscale => (c - 2 * d - d * q, None),
        ParamKind::NoiseVar => (c - 2 * d - d * q - q, None),
    };
    ParamPath {
        state: Index::At(s),
        kind,
        index: [Index::At(i), j.map_or(Index::All, Index::At)],
    }
}

impl fmt::Display for ParamPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "states[{}].{}[{}]",
            self.state,
            self.kind.name(),
            self.index[0]
        )?;
        if self.kind == ParamKind::Sensitivity {
            write!(f, "[{}]", self.index[1])?;
        }
        Ok(())
    }
}

fn parse_index(s: &str) -> Result<Index, String> {
    match s.trim() {
        "*" => Ok(Index::All),
        t => t
            .parse()
            .map(Index::At)
            .map_err(|_| format!("index {t:?} is neither a whole number nor *")),
    }
}

/// `[a][b]…` into its entries.
fn parse_brackets(mut s: &str) -> Result<Vec<Index>, String> {
    let mut out = Vec::new();
    while !s.is_empty() {
        let rest = s
            .strip_prefix('[')
            .ok_or_else(|| format!("expected [index] at {s:?}"))?;
        let end = rest
            .find(']')
            .ok_or_else(|| format!("missing ] in {s:?}"))?;
        out.push(parse_index(&rest[..end])?);
        s = &rest[end + 1..];
    }
    Ok(out)
}

impl FromStr for ParamPath {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        let t = text.trim();
        let (state, rest) = match t.strip_prefix("states[") {
            Some(r) => {
                let end = r.find(']').ok_or_else(|| format!("missing ] in {t:?}"))?;
                let body = r[end + 1..]
                    .strip_prefix('.')
                    .ok_or_else(|| format!("expected . after states[…] in {t:?}"))?;
                (parse_index(&r[..end])?, body)
            }
            None => (Index::All, t),
        };
        let name_end = rest.find('[').unwrap_or(rest.len());
        let name = &rest[..name_end];
        let kind = match name {
            "noise" => ParamKind::NoiseVar,
            n => ParamKind::ALL
                .into_iter()
                .find(|k| k.name() == n)
                .ok_or_else(|| {
                    format!(
                        "unknown parameter {n:?} in {t:?}: expected spring, damper, \
                         sensitivity, lengthscale or noise_var"
                    )
                })?,
        };
        let idx = parse_brackets(&rest[name_end..]).map_err(|e| format!("{e} (in {t:?})"))?;
        if idx.len() > kind.n_indices() {
            return Err(format!(
                "{t:?} has {} indices; {} takes at most {}",
                idx.len(),
                kind.name(),
                kind.n_indices()
            ));
        }
        let mut index = [Index::All; 2];
        index[..idx.len()].copy_from_slice(&idx);
        Ok(Self { state, kind, index })
    }
}

impl Serialize for ParamPath {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ParamPath {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// A tie group as the command line and Python write it: paths separated by commas, e.g.
/// `lengthscale` or `spring[0],spring[1]`.
///
/// # Errors
/// The first path that does not parse, as a sentence.
pub fn parse_group(s: &str) -> Result<Vec<ParamPath>, String> {
    s.split(',').map(str::parse).collect()
}

/// A parameter held at a value during fitting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fixed {
    /// The parameters.
    pub parameter: ParamPath,
    /// Their value (model units).
    pub value: f64,
}

impl FromStr for Fixed {
    type Err = String;
    /// `PARAM=VALUE`, e.g. `sensitivity=1` or `states[0].spring[1]=2.5`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (path, value) = s.rsplit_once('=').ok_or_else(|| {
            format!("{s:?}: expected PARAM=VALUE, e.g. sensitivity=1 or 'states[0].spring[1]=2.5'")
        })?;
        let parameter: ParamPath = path.parse()?;
        let value: f64 = value
            .trim()
            .parse()
            .map_err(|_| format!("{s:?}: the value {:?} is not a number", value.trim()))?;
        Ok(Self { parameter, value })
    }
}

/// Fixed and tied parameters. A tie group makes the parameters it names **within each state**
/// share one value (a group never links two states: each state's M-step is separate), e.g.
/// `[lengthscale]` gives every state one lengthscale for all its forces. A tied group with a
/// fixed member is fixed as a whole.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Constraints {
    /// Fixed parameters.
    #[serde(default)]
    pub fixed: Vec<Fixed>,
    /// Tie groups.
    #[serde(default)]
    pub tied: Vec<Vec<ParamPath>>,
}

impl Constraints {
    /// Whether nothing is fixed or tied.
    pub fn is_empty(&self) -> bool {
        self.fixed.is_empty() && self.tied.is_empty()
    }

    /// The same constraints with user-unit values converted to model units (input scale `c`).
    #[must_use]
    pub fn to_model_units(&self, c: f64) -> Self {
        Self {
            fixed: self
                .fixed
                .iter()
                .map(|f| Fixed {
                    parameter: f.parameter,
                    value: f.value / c.powi(f.parameter.kind.scale_power()),
                })
                .collect(),
            tied: self.tied.clone(),
        }
    }

    /// Resolves the constraints for `k` states, `d` outputs and `q` forces into one
    /// [`StateMap`] per state.
    ///
    /// # Errors
    /// `(item, reason)`: the fixed value or tie group at fault, as the user would write it,
    /// and what is wrong (an index out of range, a value out of range, two values for one
    /// parameter, a tie across states or kinds, a tie that names one parameter per state).
    pub fn resolve(&self, k: usize, d: usize, q: usize) -> Result<Vec<StateMap>, (String, String)> {
        let n = 2 * d + d * q + q + d;
        let mut fixed: Vec<Vec<Option<f64>>> = vec![vec![None; n]; k];
        for f in &self.fixed {
            let item = format!("{}={}", f.parameter, f.value);
            let kind = f.parameter.kind;
            let v = f.value;
            if !v.is_finite() {
                return Err((item, "the value must be a finite number".into()));
            }
            if kind.is_positive() && v <= 0.0 {
                return Err((item, format!("a {} must be positive", kind.name())));
            }
            if kind != ParamKind::NoiseVar
                && kind.is_positive()
                && !(PARAM_MIN..=PARAM_MAX).contains(&v)
            {
                return Err((
                    item,
                    format!(
                        "a {} must lie in [{PARAM_MIN:e}, {PARAM_MAX:e}], the range where the \
                         kernel is verified",
                        kind.name()
                    ),
                ));
            }
            for (s, c) in f.parameter.expand(k, d, q).map_err(|e| (item.clone(), e))? {
                match fixed[s][c] {
                    Some(old) if old != v => {
                        return Err((
                            item,
                            format!("{} is already fixed at {old}", path_of(s, d, q, c)),
                        ));
                    }
                    _ => fixed[s][c] = Some(v),
                }
            }
        }
        // union-find over coordinates, per state
        let mut parent: Vec<Vec<usize>> = vec![(0..n).collect(); k];
        fn root(p: &mut [usize], mut i: usize) -> usize {
            while p[i] != i {
                p[i] = p[p[i]];
                i = p[i];
            }
            i
        }
        for group in &self.tied {
            let item = group
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(",");
            let explicit: std::collections::BTreeSet<usize> = group
                .iter()
                .filter_map(|p| match p.state {
                    Index::At(s) => Some(s),
                    Index::All => None,
                })
                .collect();
            if explicit.len() > 1 {
                return Err((
                    item,
                    "a tie links parameters within one state (each state's M-step is \
                     separate); use states[*] or one state index"
                        .into(),
                ));
            }
            let kinds: std::collections::BTreeSet<&str> =
                group.iter().map(|p| p.kind.name()).collect();
            if kinds.len() > 1 {
                return Err((
                    item,
                    "a tie links parameters of one kind (e.g. lengthscale or noise_var)".into(),
                ));
            }
            let mut per_state: Vec<Vec<usize>> = vec![Vec::new(); k];
            for p in group {
                for (s, c) in p.expand(k, d, q).map_err(|e| (item.clone(), e))? {
                    if explicit.first().is_none_or(|&e| e == s) {
                        per_state[s].push(c);
                    }
                }
            }
            if per_state.iter().all(|cs| {
                let mut u = cs.clone();
                u.sort_unstable();
                u.dedup();
                u.len() < 2
            }) {
                return Err((
                    item,
                    "names one parameter per state, so there is nothing to tie (ties link \
                     parameters within a state, e.g. the lengthscales of several forces)"
                        .into(),
                ));
            }
            for (s, cs) in per_state.iter().enumerate() {
                for w in cs.windows(2) {
                    let (a, b) = (root(&mut parent[s], w[0]), root(&mut parent[s], w[1]));
                    if a != b {
                        parent[s][b.max(a)] = b.min(a);
                    }
                }
            }
        }
        let mut maps = Vec::with_capacity(k);
        for s in 0..k {
            // a tied group with a fixed member is fixed; two different values are a conflict
            let mut group_value: Vec<Option<f64>> = vec![None; n];
            for (c, value) in fixed[s].iter().enumerate() {
                if let Some(v) = *value {
                    let r = root(&mut parent[s], c);
                    match group_value[r] {
                        Some(old) if old != v => {
                            return Err((
                                path_of(s, d, q, c).to_string(),
                                format!(
                                    "is tied to a parameter fixed at {old} but fixed at {v} \
                                     itself"
                                ),
                            ));
                        }
                        _ => group_value[r] = Some(v),
                    }
                }
            }
            let mut free_of_root: Vec<Option<usize>> = vec![None; n];
            let mut slots = Vec::with_capacity(n);
            let mut n_free = 0;
            for c in 0..n {
                let r = root(&mut parent[s], c);
                if let Some(v) = group_value[r] {
                    slots.push(Slot::Fixed(v));
                } else {
                    let j = *free_of_root[r].get_or_insert_with(|| {
                        n_free += 1;
                        n_free - 1
                    });
                    slots.push(Slot::Free(j));
                }
            }
            maps.push(StateMap { slots, n_free });
        }
        Ok(maps)
    }
}

/// Where one coordinate of a state gets its value during fitting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Slot {
    /// The free parameter with this index (shared by tied coordinates).
    Free(usize),
    /// A fixed value (model units, the parameter's own scale).
    Fixed(f64),
}

/// One state's coordinates (see [`coordinate`]) mapped to its free parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct StateMap {
    /// One slot per coordinate.
    pub slots: Vec<Slot>,
    /// Number of free parameters.
    pub n_free: usize,
}

impl StateMap {
    /// Every coordinate free, none tied.
    pub fn identity(n: usize) -> Self {
        Self {
            slots: (0..n).map(Slot::Free).collect(),
            n_free: n,
        }
    }

    /// Whether every coordinate is its own free parameter.
    pub fn is_identity(&self) -> bool {
        self.n_free == self.slots.len()
            && self
                .slots
                .iter()
                .enumerate()
                .all(|(i, s)| *s == Slot::Free(i))
    }
}

/// The family of a prior. Positive parameters take [`PriorFamily::LogNormal`], sensitivities
/// [`PriorFamily::Normal`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PriorFamily {
    /// `ln x ~ N(location, scale²)`; the log prior is that normal density of `ln x`.
    LogNormal,
    /// `x ~ N(location, scale²)`.
    Normal,
}

/// A prior on the parameters a path names (model units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prior {
    /// The parameters.
    pub parameter: ParamPath,
    /// The family.
    pub family: PriorFamily,
    /// Location: the mean of `ln x` (log-normal) or of `x` (normal).
    pub location: f64,
    /// Scale: the standard deviation of `ln x` or `x`, `> 0`.
    pub scale: f64,
    /// The prior's support starts here (springs, dampers and lengthscales only): the fit keeps
    /// the parameter at or above it. `None`: the kernel's range alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lower: Option<f64>,
    /// The prior's support ends here (springs, dampers and lengthscales only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper: Option<f64>,
}

impl Prior {
    /// Checks the family against the kind and the numbers.
    ///
    /// # Errors
    /// A sentence saying what is wrong.
    pub fn check(&self) -> Result<(), String> {
        let want = if self.parameter.kind.is_positive() {
            PriorFamily::LogNormal
        } else {
            PriorFamily::Normal
        };
        if self.family != want {
            return Err(format!(
                "a prior on {} must be {}",
                self.parameter.kind.name(),
                if want == PriorFamily::LogNormal {
                    "log-normal"
                } else {
                    "normal"
                }
            ));
        }
        if !self.location.is_finite() {
            return Err(format!("location {} is not finite", self.location));
        }
        if !(self.scale > 0.0 && self.scale.is_finite()) {
            return Err(format!("scale {} is not a positive number", self.scale));
        }
        if self.lower.is_some() || self.upper.is_some() {
            if matches!(
                self.parameter.kind,
                ParamKind::Sensitivity | ParamKind::NoiseVar
            ) {
                return Err(format!(
                    "bounds are for springs, dampers and lengthscales, not {}",
                    self.parameter.kind.name()
                ));
            }
            let (lo, hi) = self.bounds();
            if !(lo > 0.0 && lo < hi && hi.is_finite()) {
                return Err(format!(
                    "bounds [{lo:e}, {hi:e}] are not an interval within [{PARAM_MIN:e}, \
                     {PARAM_MAX:e}]"
                ));
            }
        }
        Ok(())
    }

    /// The range the fit keeps the parameter in: the prior's bounds within the kernel's
    /// `[PARAM_MIN, PARAM_MAX]`.
    pub fn bounds(&self) -> (f64, f64) {
        (
            self.lower.map_or(PARAM_MIN, |l| l.max(PARAM_MIN)),
            self.upper.map_or(PARAM_MAX, |u| u.min(PARAM_MAX)),
        )
    }

    /// `ln N(u; location, scale²)` and its derivative in `u`, where `u` is `ln x` (log-normal)
    /// or `x` (normal).
    pub fn log_density(&self, u: f64) -> (f64, f64) {
        const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;
        let z = (u - self.location) / self.scale;
        (
            -0.5 * z * z - self.scale.ln() - HALF_LN_2PI,
            -z / self.scale,
        )
    }
}

/// Which priors a fit uses.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum PriorChoice {
    /// The weak default priors, set from the data and the sample locations (`docs/model.md`,
    /// "Priors").
    #[default]
    Default,
    /// No priors: maximum likelihood.
    None,
    /// These priors (model units); later entries override earlier ones on the same parameter.
    Given(Vec<Prior>),
}

impl FromStr for PriorChoice {
    type Err = String;
    /// `default` or `none`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "default" => Ok(Self::Default),
            "none" => Ok(Self::None),
            _ => Err(format!(
                "{s:?}: expected default (the weak default priors) or none (maximum likelihood)"
            )),
        }
    }
}

impl fmt::Display for PriorChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Default => f.write_str("default"),
            Self::None => f.write_str("none"),
            Self::Given(p) => write!(f, "{} given priors", p.len()),
        }
    }
}

/// Resolves priors into one optional prior per (state, coordinate); later entries win.
///
/// # Errors
/// `(item, reason)` naming the prior at fault.
pub fn resolve_priors(
    priors: &[Prior],
    k: usize,
    d: usize,
    q: usize,
) -> Result<Vec<Vec<Option<Prior>>>, (String, String)> {
    let n = 2 * d + d * q + q + d;
    let mut out = vec![vec![None; n]; k];
    for p in priors {
        let item = p.parameter.to_string();
        p.check().map_err(|e| (item.clone(), e))?;
        for (s, c) in p.parameter.expand(k, d, q).map_err(|e| (item.clone(), e))? {
            out[s][c] = Some(p.clone());
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(s: &str) -> ParamPath {
        s.parse().unwrap()
    }

    #[test]
    fn paths_parse_short_and_full_forms_and_print_the_full_one() {
        for (text, full) in [
            ("spring", "states[*].spring[*]"),
            ("noise", "states[*].noise_var[*]"),
            ("sensitivity[1]", "states[*].sensitivity[1][*]"),
            ("states[2].sensitivity[0][1]", "states[2].sensitivity[0][1]"),
            (" states[*].lengthscale[0] ", "states[*].lengthscale[0]"),
        ] {
            assert_eq!(path(text).to_string(), full);
            assert_eq!(path(full), path(text));
        }
        for bad in [
            "springs",
            "spring[0][1]",
            "states[x].spring",
            "states[0]spring",
            "spring[",
            "sensitivity[0][0][0]",
            "",
        ] {
            assert!(bad.parse::<ParamPath>().is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn expansion_names_every_coordinate_once_and_checks_ranges() {
        let (k, d, q) = (3, 2, 2);
        let n = 2 * d + d * q + q + d;
        let mut seen = vec![vec![0; n]; k];
        for kind in ParamKind::ALL {
            for (s, c) in ParamPath::every(kind).expand(k, d, q).unwrap() {
                assert_eq!(kind_of(d, q, c), kind);
                assert_eq!(path_of(s, d, q, c).expand(k, d, q).unwrap(), vec![(s, c)]);
                seen[s][c] += 1;
            }
        }
        assert!(seen.iter().flatten().all(|&x| x == 1));
        let e = path("states[3].spring").expand(k, d, q).unwrap_err();
        assert!(e.contains("state index 3") && e.contains("0 to 2"), "{e}");
        let e = path("sensitivity[0][2]").expand(k, d, q).unwrap_err();
        assert!(e.contains("force index 2"), "{e}");
    }

    #[test]
    fn ties_share_a_free_parameter_and_fixed_members_fix_the_group() {
        let (k, d, q) = (2, 2, 3);
        let n = 2 * d + d * q + q + d;
        let c = Constraints {
            fixed: vec![
                Fixed {
                    parameter: path("sensitivity"),
                    value: 1.0,
                },
                Fixed {
                    parameter: path("states[1].noise_var[0]"),
                    value: 0.5,
                },
            ],
            tied: vec![vec![path("lengthscale")], vec![path("noise_var")]],
        };
        let maps = c.resolve(k, d, q).unwrap();
        // state 0: 2 springs + 2 dampers + 1 lengthscale + 1 noise free
        assert_eq!(maps[0].n_free, 6);
        // state 1: its noise group is fixed by the fixed member
        assert_eq!(maps[1].n_free, 5);
        let l = coordinate(d, q, ParamKind::Lengthscale, 0, 0);
        assert!(matches!(maps[0].slots[l], Slot::Free(_)));
        assert_eq!(maps[0].slots[l], maps[0].slots[l + 1]);
        assert_eq!(maps[0].slots[l], maps[0].slots[l + 2]);
        let nz = coordinate(d, q, ParamKind::NoiseVar, 1, 0);
        assert_eq!(maps[1].slots[nz], Slot::Fixed(0.5));
        assert_eq!(
            maps[0].slots[coordinate(d, q, ParamKind::Sensitivity, 1, 2)],
            Slot::Fixed(1.0)
        );
        assert!(StateMap::identity(n).is_identity());
        assert!(!maps[0].is_identity());
    }

    #[test]
    fn bad_constraints_are_refused_with_the_item_named() {
        let (k, d, q) = (2, 2, 1);
        let fix = |p: &str, v: f64| Constraints {
            fixed: vec![Fixed {
                parameter: path(p),
                value: v,
            }],
            tied: vec![],
        };
        let tie = |ps: &[&str]| Constraints {
            fixed: vec![],
            tied: vec![ps.iter().map(|p| path(p)).collect()],
        };
        for (c, item, reason) in [
            (fix("spring", -1.0), "states[*].spring[*]=-1", "positive"),
            (
                fix("damper", 1e9),
                "states[*].damper[*]=1000000000",
                "range",
            ),
            (fix("sensitivity", f64::NAN), "sensitivity", "finite"),
            (fix("states[2].spring", 1.0), "states[2]", "state index 2"),
            (tie(&["lengthscale"]), "lengthscale", "nothing to tie"),
            (
                tie(&["states[0].spring[0]", "states[1].spring[0]"]),
                "states[0]",
                "within one state",
            ),
            (tie(&["spring[0]", "damper[0]"]), "spring", "one kind"),
        ] {
            let (i, r) = c.resolve(k, d, q).unwrap_err();
            assert!(i.contains(item) && r.contains(reason), "{i}: {r}");
        }
        let c = Constraints {
            fixed: vec![
                Fixed {
                    parameter: path("spring[0]"),
                    value: 1.0,
                },
                Fixed {
                    parameter: path("spring[1]"),
                    value: 2.0,
                },
            ],
            tied: vec![vec![path("spring")]],
        };
        let (i, r) = c.resolve(k, d, q).unwrap_err();
        assert!(
            i.contains("spring[1]") && r.contains("fixed at 1"),
            "{i}: {r}"
        );
    }

    #[test]
    fn priors_check_their_family_and_resolve_last_wins() {
        let p = |s: &str, family, location| Prior {
            parameter: path(s),
            family,
            location,
            scale: 2.0,
            lower: None,
            upper: None,
        };
        assert!(
            p("spring", PriorFamily::Normal, 0.0)
                .check()
                .unwrap_err()
                .contains("log-normal")
        );
        assert!(
            p("sensitivity", PriorFamily::LogNormal, 0.0)
                .check()
                .is_err()
        );
        let r = resolve_priors(
            &[
                p("spring", PriorFamily::LogNormal, 0.0),
                p("states[1].spring[0]", PriorFamily::LogNormal, 3.0),
            ],
            2,
            1,
            1,
        )
        .unwrap();
        assert_eq!(r[0][0].as_ref().unwrap().location, 0.0);
        assert_eq!(r[1][0].as_ref().unwrap().location, 3.0);
        assert!(r[0][1].is_none());
        // the log density is the normal one, with its derivative
        let pr = p("spring", PriorFamily::LogNormal, 1.0);
        let (v, g) = pr.log_density(2.0);
        let want = -0.5 * 0.25 - 2f64.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((v - want).abs() < 1e-14 && (g + 0.25).abs() < 1e-14);
    }

    #[test]
    fn the_command_line_spellings_parse() {
        let f: Fixed = "states[0].spring[1] = 2.5".parse().unwrap();
        assert_eq!((f.parameter, f.value), (path("states[0].spring[1]"), 2.5));
        assert!(
            "sensitivity"
                .parse::<Fixed>()
                .unwrap_err()
                .contains("PARAM=VALUE")
        );
        assert!(
            "spring=x"
                .parse::<Fixed>()
                .unwrap_err()
                .contains("not a number")
        );
        assert_eq!(
            parse_group("spring[0],spring[1]").unwrap(),
            vec![path("spring[0]"), path("spring[1]")]
        );
        assert!(parse_group("spring[0],springs").is_err());
        assert_eq!("none".parse::<PriorChoice>(), Ok(PriorChoice::None));
        assert_eq!("default".parse::<PriorChoice>(), Ok(PriorChoice::Default));
        assert!(
            "flat"
                .parse::<PriorChoice>()
                .unwrap_err()
                .contains("expected default")
        );
    }

    #[test]
    fn json_round_trip() {
        let c = Constraints {
            fixed: vec![Fixed {
                parameter: path("sensitivity"),
                value: 1.0,
            }],
            tied: vec![vec![path("lengthscale")]],
        };
        let s = serde_json::to_string(&c).unwrap();
        assert_eq!(
            s,
            r#"{"fixed":[{"parameter":"states[*].sensitivity[*][*]","value":1.0}],"tied":[["states[*].lengthscale[*]"]]}"#
        );
        assert_eq!(serde_json::from_str::<Constraints>(&s).unwrap(), c);
    }
}
