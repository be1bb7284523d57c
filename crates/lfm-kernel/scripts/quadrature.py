#!/usr/bin/env python3
"""Independent high-precision ground truth for the second-order LFM covariance kernel.

Convention
----------
Each output d obeys  y_d'' + C_d y_d' + B_d y_d = sum_q S[d][q] u_q(t),  y_d(0) = y_d'(0) = 0
(unit mass); the u_q are independent zero-mean GPs with covariance exp(-(t-t')^2 / l_q^2)
(unit variance, l^2 not 2 l^2).  With the Green's function

    G_d(s) = (exp(-g1 s) - exp(-g2 s)) / (g2 - g1),   g1,2 = C/2 -+ sqrt(C^2/4 - B)

(complex square root; G_d(s) = s exp(-C s / 2) when C^2 = 4B exactly),

    K[i][j] = sum_q S[d][q] S[d'][q] int_0^t dtau G_d(t - tau) J_q(tau),
    J_q(tau) = int_0^t' dx G_d'(t' - x) exp(-(tau - x)^2 / l_q^2),

with d = outputs_t[i], t = t[i], d' = outputs_tp[j], t' = tp[j].

Method A (the stored values)
----------------------------
* J_q(tau) in closed form, per root g of output d':
      int_0^t' exp(-g (t'-x)) exp(-(x-tau)^2/l^2) dx
        = (l sqrt(pi)/2) exp(P) [erf(z1) - erf(z0)],
      P = -g (t'-tau) + g^2 l^2 / 4,  z1 = (t'-tau)/l - g l/2,  z0 = -tau/l - g l/2,
  where erf(z1) - erf(z0) is written with erfc on the right half-plane only
  (erfc(z0)-erfc(z1), erfc(-z1)-erfc(-z0) or 2-erfc(-z0)-erfc(z1)), so that every product
  exp(P) erfc(.) is bounded; evaluated with mpmath (no overflow) at `inner_dps` digits.
  erfc of complex argument: mpmath.erfc, except for 0.75 <= |z| <= 16 where a Taylor
  expansion about the nearest lattice point (centre value from mpmath.erfc, Hermite
  coefficients) is used for speed; it agrees with mpmath.erfc to the working precision
  (`--selftest`).
  Under-damped roots are a conjugate pair, so J = Im(J_{g1}) / omega.  At exact critical
  damping J = -dJ_g/dg at g = C/2, also in closed form (erfc plus two Gaussians).
* The outer integral over tau by mpmath.quad (tanh-sinh) at `outer_dps` digits on a
  breakpoint grid: the feature points 0, t (all row times of the column) and t', geometric
  grading (ratio 4) away from every feature point starting at the smallest scale
  min(l, 1/|g|), and a maximum spacing of one period of the fastest oscillation (within
  62/rho below each t, where the integrand can matter).  Each
  entry's integrand is normalised by a coarse estimate of its size; sub-intervals whose
  tanh-sinh error estimate exceeds `rtol` are bisected.
* Run twice: A2 (stored; outer 30 digits, inner 56 digits, rtol 1e-25) and A1 (outer 22
  digits, inner 44 digits, rtol 1e-19, every interval additionally split at 0.4142 of its
  length, so all nodes differ).  max|A1 - A2| bounds the error of the cruder A1 and hence,
  conservatively, of A2.

Method B (cross-check of a few entries per case)
------------------------------------------------
A plain composite Gauss-Legendre double integral (24 own Legendre nodes per panel, mpmath at
32 digits)
of the raw integrand G_d(t-tau) G_d'(t'-x) exp(-(tau-x)^2/l^2), G evaluated directly from
its roots (no special functions).  The region is truncated where the integrand is provably
negligible: |tau - x| <= 10 l (exp(-100)) and s <= 60/rho for a Green's function decaying
like exp(-rho s) (relative 1e-26).  Inner x panels: a fixed grid of width <= l when that
needs <= 400 panels, else panels that follow the Gaussian ridge x = tau.  Entries entirely
outside the truncated region (negligible, e.g. K(0.5, 1000) ~ 1e-66) are not checked.
In symmetric cases one off-diagonal entry is also recomputed with the roles of t and t'
exchanged (closed form in the other variable) -- `symmetry_check`.

abs_accuracy = max(max|A1 - A2|, max over checked entries |A2 - B|, summed tanh-sinh error
estimate, 2^-52 max|K|), the last term covering the rounding of the stored doubles.

Usage
-----
    python3 quadrature.py                 # generate every fixture (parallel, --jobs 2)
    python3 quadrature.py --only NAME     # one case (repeatable, substring of name allowed)
    python3 quadrature.py --check         # recompute existing fixture files (from their own
                                          # params) with method A1 and compare
    python3 quadrature.py --list          # list the cases
    python3 quadrature.py --selftest      # erfc and closed-form J against mpmath.erfc/quad
    python3 quadrature.py --readme        # rewrite tests/fixtures/README.md from the files
Only mpmath is required.
"""

import argparse
import bisect
import json
import math
import os
import sys
import time
from multiprocessing import Pool

import mpmath as mp
from mpmath import mpf, mpc

HERE = os.path.dirname(os.path.abspath(__file__))
FIXDIR = os.path.normpath(os.path.join(HERE, "..", "tests", "fixtures"))

CONVENTION = (
    "y_d''(t) + C_d y_d'(t) + B_d y_d(t) = sum_q S[d][q] u_q(t), y_d(0) = y_d'(0) = 0 "
    "(unit mass); u_q independent GPs with k_q(t,t') = exp(-(t-t')^2 / l_q^2) (unit "
    "variance, NOT normalised, l^2 not 2 l^2); K[i][j] = cov(y_{outputs_t[i]}(t[i]), "
    "y_{outputs_tp[j]}(tp[j])), noise-free; output indices are 0-based; spring = B, "
    "damper = C, sensitivity[d][q] = S_dq"
)

# A2 is stored; A1 (lower precision, every interval split at 0.4142, so all nodes differ)
# is the comparison run.
CFG_A1 = dict(name="A1", outer_dps=22, inner_dps=44, split=0.41421356, maxdeg=6, rtol=1e-19)
CFG_A2 = dict(name="A2", outer_dps=30, inner_dps=56, split=None, maxdeg=7, rtol=1e-25)

V_GAUSS = 10.0  # Gaussian window half-width in units of l (exp(-100))
T_DECAY = 60.0  # Green's-function window in units of 1/rho (method B truncation)
T_DENSE = 62.0  # method A: max spacing enforced only within 62/rho of t (exp(-62) = 1e-27)
GRADE = 4.0  # geometric grading ratio of the breakpoints
B_NODES = 24  # Gauss-Legendre nodes per panel in method B


def log(msg):
    sys.stderr.write("[%s] %s\n" % (time.strftime("%H:%M:%S"), msg))
    sys.stderr.flush()


# --------------------------------------------------------------------------------------
# Outputs: roots, Green's function, closed-form inner integral
# --------------------------------------------------------------------------------------


class Output:
    """One output's ODE y'' + C y' + B y = f; all numbers at the given precision."""

    def __init__(self, B, C, dps):
        self.dps = dps
        with mp.workdps(dps):
            self.B = mpf(B)
            self.C = mpf(C)
            a = self.C / 2
            self.a = a
            disc = a * a - self.B  # exact: C is a double, C^2 fits in the working precision
            self.disc = disc
            if disc == 0:
                self.kind = "critical"
                self.rho = a
                self.gabs = [a]
                self.omega = mpf(0)
            elif disc > 0:
                self.kind = "over"
                beta = mp.sqrt(disc)
                self.g2 = a + beta
                self.g1 = self.B / self.g2  # = a - beta without cancellation
                self.rho = self.g1
                self.gabs = [self.g1, self.g2]
                self.omega = mpf(0)
            else:
                self.kind = "under"
                w = mp.sqrt(-disc)
                self.w = w
                self.g1 = mpc(a, -w)
                self.g2 = mpc(a, w)
                self.rho = a
                self.gabs = [abs(self.g1)]
                self.omega = w

    # Green's function, evaluated directly (also used by method B)
    def G(self, s):
        if self.kind == "critical":
            return s * mp.exp(-self.a * s)
        if self.kind == "over":
            return (mp.exp(-self.g1 * s) - mp.exp(-self.g2 * s)) / (self.g2 - self.g1)
        return mp.exp(-self.a * s) * mp.sin(self.w * s) / self.w

    def J(self, tp, l, tau):
        """int_0^tp G(tp - x) exp(-(tau - x)^2 / l^2) dx in closed form."""
        if self.kind == "critical":
            return J_crit(self.a, tp, l, tau)
        if self.kind == "under":
            return J_root(self.g1, tp, l, tau).imag / self.w
        return (J_root(self.g1, tp, l, tau) - J_root(self.g2, tp, l, tau)) / (self.g2 - self.g1)


def _re(z):
    return z.real if isinstance(z, mpc) else z


# --------------------------------------------------------------------------------------
# erfc of complex argument.  mpmath's own complex erfc (1F1 / U series with automatic
# precision control) is exact but slow (1-3 ms) for 2 < |z| < 12.  There we use a Taylor
# expansion about the nearest point z_c of the lattice (h Z) + i (h Z),
#     erfc(z_c + d) = exp(-z_c^2) sum_n b_n d^n,  b_0 = erfc(z_c) exp(z_c^2),
#     b_n = -(2/sqrt(pi)) H_{n-1}(-z_c) / n!   (n >= 1, Hermite polynomials),
# with the centre value erfc(z_c) from mpmath, the coefficients at 80 extra bits and the
# polynomial evaluated in fixed point with W = prec + 100 bits; |d| <= h/sqrt(2) = 0.177.
# Truncation at 2^-(prec+40) of a lower bound of |sum|; the terms never exceed the sum by
# more than exp(4 |z| |d|) |z| sqrt(pi) < 2^20 on |z| <= 16, so the result is accurate to
# the working precision (checked against mpmath.erfc by `--selftest`).
# --------------------------------------------------------------------------------------

TAY_H = 0.25
TAY_RMIN = 0.75
TAY_RMAX = 16.0
_TAYLOR = {}


def _taylor_centre(kx, ky, prec):
    h = mpf(TAY_H)
    W = prec + 100
    with mp.workprec(prec + 80):
        zc = mpc(kx * h, ky * h)
        Ec = mp.erfc(zc) if ky else mpc(mp.erfc(zc.real), 0)
        mc = mp.exp(-zc * zc)
        r = h / mp.sqrt(2) * mpf("1.001")
        L = mpf(1) / (4 * (abs(zc) + 1)) * mp.exp(-2 * abs(zc) * r - r * r)
        thresh = mp.ldexp(L, -(prec + 40))
        u = -zc
        c = -2 / mp.sqrt(mp.pi)
        coefs = [Ec / mc]
        Hm, H = mpc(0), mpc(1)  # H_{-1} (unused), H_0
        fact = mpf(1)
        rn = mpf(1)
        small = 0
        n = 0
        while True:
            n += 1
            fact *= n
            rn *= r
            b = c * H / fact
            coefs.append(b)
            if abs(b) * rn < thresh and n > 2 * abs(zc) * r + 4:
                small += 1
                if small >= 4:
                    break
            else:
                small = 0
            # H_n from H_{n-1}, H_{n-2}
            Hm, H = H, 2 * u * H - 2 * (n - 1) * Hm
            if n > 400:
                raise RuntimeError("erfc Taylor series did not converge")
        to_fixed = mp.libmp.to_fixed
        cr = [to_fixed(mpf(b.real)._mpf_, W) for b in coefs]
        ci = [to_fixed(mpf(b.imag)._mpf_, W) for b in coefs]
    ent = (W, cr, ci, zc, mc)
    _TAYLOR[(kx, ky, prec)] = ent
    return ent


def erfc_c(z):
    """erfc(z), real or complex z, to the working precision."""
    if not isinstance(z, mpc):
        return mp.erfc(z)
    az = abs(z)
    if az < TAY_RMIN or az > TAY_RMAX:
        return mp.erfc(z)
    prec = mp.mp.prec
    kx = int(mp.nint(z.real / TAY_H))
    ky = int(mp.nint(z.imag / TAY_H))
    ent = _TAYLOR.get((kx, ky, prec))
    if ent is None:
        ent = _taylor_centre(kx, ky, prec)
    W, cr, ci, zc, mc = ent
    to_fixed = mp.libmp.to_fixed
    with mp.workprec(prec + 20):
        dz = z - zc
        dr = to_fixed(dz.real._mpf_, W)
        di = to_fixed(dz.imag._mpf_, W)
        ar, ai = cr[-1], ci[-1]
        for n in range(len(cr) - 2, -1, -1):
            ar, ai = ((ar * dr - ai * di) >> W) + cr[n], ((ar * di + ai * dr) >> W) + ci[n]
        S = mpc(mpf((ar, -W)), mpf((ai, -W)))
        res = mc * S
    return +res


def exp_times_erfdiff(P, z0, z1):
    """exp(P) * (erf(z1) - erf(z0)) with Re z1 >= Re z0, using erfc on Re >= 0 only."""
    eP = mp.exp(P)
    if _re(z0) >= 0:
        return eP * erfc_c(z0) - eP * erfc_c(z1)
    if _re(z1) <= 0:
        return eP * erfc_c(-z1) - eP * erfc_c(-z0)
    return 2 * eP - eP * erfc_c(-z0) - eP * erfc_c(z1)


def J_root(g, tp, l, tau):
    """int_0^tp exp(-g (tp - x)) exp(-(x - tau)^2 / l^2) dx (g real or complex)."""
    m = tp - tau
    P = -g * m + g * g * l * l / 4
    z1 = m / l - g * l / 2
    z0 = -tau / l - g * l / 2
    return (l * mp.sqrt(mp.pi) / 2) * exp_times_erfdiff(P, z0, z1)


def J_crit(a, tp, l, tau):
    """int_0^tp (tp - x) exp(-a (tp - x)) exp(-(x - tau)^2 / l^2) dx = -d/dg J_root at g = a."""
    m = tp - tau
    P = -a * m + a * a * l * l / 4
    z1 = m / l - a * l / 2
    z0 = -tau / l - a * l / 2
    dP = -m + a * l * l / 2
    E = exp_times_erfdiff(P, z0, z1)
    return -(l * mp.sqrt(mp.pi) / 2) * dP * E - (l * l / 2) * (
        mp.exp(-a * tp - (tau / l) ** 2) - mp.exp(-((m / l) ** 2))
    )


# --------------------------------------------------------------------------------------
# Breakpoints
# --------------------------------------------------------------------------------------


def make_points(lo, hi, feats, sigma0, hmax, ratio=GRADE, dense=None):
    """Breakpoints on [lo, hi] (floats): the feature points, geometric grading away from each
    feature point starting at sigma0, and a maximum spacing hmax (only on segments meeting
    one of the windows in `dense`, if given)."""
    if not hi > lo:
        return [lo, hi]
    fs = sorted(set([lo, hi] + [f for f in feats if lo < f < hi]))
    pts = set(fs)
    for a, b in zip(fs[:-1], fs[1:]):
        d = sigma0
        while d <= 0.4 * (b - a):
            pts.add(a + d)
            pts.add(b - d)
            d *= ratio
    pts = sorted(pts)
    out = [pts[0]]
    for p in pts[1:]:
        q0 = out[-1]
        gap = p - q0
        if gap > hmax and (dense is None or any(a < p and q0 < b for a, b in dense)):
            k = int(math.ceil(gap / hmax))
            for s in range(1, k):
                out.append(q0 + gap * s / k)
        if p > out[-1]:
            out.append(p)
    return out


def split_points(pts, frac):
    out = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        out.append(a + frac * (b - a))
        out.append(b)
    return out


def column_scales(outs_rows, out_col, l):
    sig = [float(l)]
    for o in list(outs_rows) + [out_col]:
        sig += [1.0 / float(g) for g in o.gabs]
    sigma0 = min(sig)
    om = max([float(o.omega) for o in outs_rows] + [0.0]) + float(out_col.omega)
    hmax = 2 * math.pi / om if om > 0 else float("inf")
    return sigma0, hmax


# --------------------------------------------------------------------------------------
# Method A
# --------------------------------------------------------------------------------------


def integrate(f, pts, cfg, stats):
    """int f over the breakpoints pts (mpf), normalised tanh-sinh with bisection."""
    with mp.workdps(cfg["outer_dps"]):
        coarse = mpf(0)
        for a, b in zip(pts[:-1], pts[1:]):
            coarse += abs(mp.quad(f, [a, b], maxdegree=2))
        if coarse == 0:
            return mpf(0), mpf(0)
        inv = 1 / coarse
        g = lambda x: f(x) * inv  # noqa: E731
        rtol = mpf(cfg["rtol"])

        def seg(a, b, depth):
            v, e = mp.quad(g, [a, b], error=True, maxdegree=cfg["maxdeg"])
            if e > rtol and depth < 10:
                stats["splits"] += 1
                m = (a + b) / 2
                v1, e1 = seg(a, m, depth + 1)
                v2, e2 = seg(m, b, depth + 1)
                return v1 + v2, e1 + e2
            return v, e

        tot = mpf(0)
        err = mpf(0)
        for a, b in zip(pts[:-1], pts[1:]):
            v, e = seg(a, b, 0)
            tot += v
            err += e
        stats["intervals"] += len(pts) - 1
        return tot * coarse, err * coarse


def compute_A(case, cfg, pairs=None, swap=False):
    """Method A for the given (i, j) pairs (default: all, or j >= i if symmetric).
    Returns dict (i, j) -> (value, error estimate), values as mpf at inner precision.
    swap=True integrates with the roles of t and t' exchanged (outer over t')."""
    dps = cfg["inner_dps"]
    P = case["params"]
    D = len(P["spring"])
    outs = [Output(P["spring"][d], P["damper"][d], dps) for d in range(D)]
    S = P["sensitivity"]
    L = P["lengthscale"]
    t, tp, ot, otp = case["t"], case["tp"], case["outputs_t"], case["outputs_tp"]
    if pairs is None:
        if is_symmetric(case):
            pairs = [(i, j) for j in range(len(tp)) for i in range(len(t)) if i <= j]
        else:
            pairs = [(i, j) for j in range(len(tp)) for i in range(len(t))]
    res = {}
    stats = {"splits": 0, "intervals": 0, "Jevals": 0}
    # column = the variable integrated in closed form
    bycol = {}
    for (i, j) in pairs:
        if swap:
            bycol.setdefault(("t", i), []).append((i, j))
        else:
            bycol.setdefault(("tp", j), []).append((i, j))
    for key, plist in sorted(bycol.items(), key=lambda kv: kv[0][1]):
        for (i, j) in plist:
            res[(i, j)] = [mpf(0), mpf(0)]
        for q in range(len(L)):
            with mp.workdps(dps):
                l = mpf(L[q])
            rows = []
            for (i, j) in plist:
                if swap:
                    do, to, dc, tc = otp[j], tp[j], ot[i], t[i]
                else:
                    do, to, dc, tc = ot[i], t[i], otp[j], tp[j]
                ss = S[do][q] * S[dc][q]
                if ss == 0 or to == 0 or tc == 0:
                    continue
                rows.append((i, j, do, to, dc, tc, ss))
            if not rows:
                continue
            dc, tc = rows[0][4], rows[0][5]
            ocol = outs[dc]
            orows = [outs[r[2]] for r in rows]
            sigma0, hmax = column_scales(orows, ocol, L[q])
            tmax = max(r[3] for r in rows)
            feats = [0.0, tc] + [r[3] for r in rows]
            # where the integrand can matter: within T_DENSE/rho below each row time (G decays
            # like exp(-rho s)), and around the column time (J decays like the column's G
            # below t' and like the Gaussian above t')
            dense = [(r[3] - T_DENSE / float(outs[r[2]].rho), r[3]) for r in rows]
            dense.append((tc - T_DENSE / float(ocol.rho) - V_GAUSS * L[q], tc + V_GAUSS * L[q]))
            base = make_points(0.0, tmax, feats, sigma0, hmax, dense=dense)
            if cfg["split"]:
                base = split_points(base, cfg["split"])
            with mp.workdps(dps):
                tcm = mpf(tc)
            memo = {}

            def Jf(tau, memo=memo, ocol=ocol, tcm=tcm, l=l):
                v = memo.get(tau)
                if v is None:
                    with mp.workdps(dps):
                        v = ocol.J(tcm, l, tau)
                    memo[tau] = v
                    stats["Jevals"] += 1
                return v

            for (i, j, do, to, _dc, _tc, ss) in rows:
                orow = outs[do]
                with mp.workdps(dps):
                    tom = mpf(to)
                pts = [mpf(p) for p in base if p < to] + [tom]

                def f(tau, orow=orow, tom=tom):
                    jv = Jf(tau)
                    with mp.workdps(dps):
                        return orow.G(tom - tau) * jv

                v, e = integrate(f, pts, cfg, stats)
                with mp.workdps(dps):
                    res[(i, j)][0] += ss * v
                    res[(i, j)][1] += abs(ss) * e
    return res, stats


def is_symmetric(case):
    return case["t"] == case["tp"] and case["outputs_t"] == case["outputs_tp"]


def full_matrix(case, res):
    n, m = len(case["t"]), len(case["tp"])
    sym = is_symmetric(case)
    K = [[mpf(0)] * m for _ in range(n)]
    for i in range(n):
        for j in range(m):
            if (i, j) in res:
                K[i][j] = res[(i, j)][0]
            elif sym and (j, i) in res:
                K[i][j] = res[(j, i)][0]
    return K


# --------------------------------------------------------------------------------------
# Method B: composite Gauss-Legendre on the raw 2-D integrand
# --------------------------------------------------------------------------------------

_GL = {}


def gl_nodes(n, dps):
    """Gauss-Legendre nodes/weights on [-1, 1] by Newton's method on P_n."""
    key = (n, dps)
    if key in _GL:
        return _GL[key]
    with mp.workdps(dps + 10):
        xs, ws = [], []
        for k in range(1, n + 1):
            x = mp.cos(mp.pi * (k - mpf(1) / 4) / (n + mpf(1) / 2))
            for _ in range(100):
                p0, p1 = mpf(1), x
                for r in range(2, n + 1):
                    p0, p1 = p1, ((2 * r - 1) * x * p1 - (r - 1) * p0) / r
                dp = n * (x * p1 - p0) / (x * x - 1)
                dx = p1 / dp
                x -= dx
                if abs(dx) < mpf(10) ** (-(dps + 8)):
                    break
            p0, p1 = mpf(1), x
            for r in range(2, n + 1):
                p0, p1 = p1, ((2 * r - 1) * x * p1 - (r - 1) * p0) / r
            dp = n * (x * p1 - p0) / (x * x - 1)
            xs.append(x)
            ws.append(2 / ((1 - x * x) * dp * dp))
    _GL[key] = (xs, ws)
    return xs, ws


def gl_panels(pts, n, dps):
    xs, ws = gl_nodes(n, dps)
    nodes = []
    for a, b in zip(pts[:-1], pts[1:]):
        a, b = mpf(a), mpf(b)
        h = (b - a) / 2
        c = (a + b) / 2
        for x, w in zip(xs, ws):
            nodes.append((c + h * x, h * w))
    return nodes


def B_window(o, T=T_DECAY):
    return T / float(o.rho)


def method_B_entry(case, i, j, n=None, dps=32, cost_only=False):
    """Composite Gauss-Legendre double integral of the raw integrand for entry (i, j).
    Inner x panels: a fixed grid of width <= l over [0, t'] (Green's-function values cached)
    when that takes <= 400 panels, else panels that follow the ridge x = tau."""
    n = n or B_NODES
    P = case["params"]
    outs = [Output(P["spring"][d], P["damper"][d], dps) for d in range(len(P["spring"]))]
    S = P["sensitivity"]
    d, t = case["outputs_t"][i], case["t"][i]
    d2, tp = case["outputs_tp"][j], case["tp"][j]
    o1, o2 = outs[d], outs[d2]
    cost = 0
    nonempty = False
    total = mpf(0)
    for q, l in enumerate(P["lengthscale"]):
        ss = S[d][q] * S[d2][q]
        if ss == 0 or t == 0 or tp == 0:
            continue
        sigma0, hmax = column_scales([o1], o2, l)
        lo = max(0.0, t - B_window(o1), tp - B_window(o2) - V_GAUSS * l)
        hi = min(t, tp + V_GAUSS * l)
        if not hi > lo:
            continue
        nonempty = True
        # the inner integral varies on the scale max(l, 1/|g|): cap the outer panels there
        sig_g = min(1.0 / float(g) for o in (o1, o2) for g in o.gabs)
        tpts = make_points(lo, hi, [0.0, t, tp], sigma0, min(hmax, max(l, sig_g)))
        xlo_all = max(0.0, tp - B_window(o2))
        fixed = (tp - xlo_all) / l <= 400
        if fixed:
            xpts = make_points(xlo_all, tp, [0.0, tp], sigma0, min(hmax, l))
        hx = min(hmax, 2 * l)
        if cost_only:
            # number of integrand evaluations, inner nodes counted at three tau values
            nx = 0
            for ftau in (lo, (lo + hi) / 2, hi):
                xlo = max(xlo_all, ftau - V_GAUSS * l)
                xhi = min(tp, ftau + V_GAUSS * l)
                if xhi > xlo:
                    if fixed:
                        nx += n * sum(1 for a, b in zip(xpts[:-1], xpts[1:])
                                      if b > xlo and a < xhi)
                    else:
                        nx += n * (len(make_points(xlo, xhi, [0.0, tp, ftau], sigma0, hx)) - 1)
            cost += (len(tpts) - 1) * n * nx / 3.0
            continue
        with mp.workdps(dps):
            lm = mpf(l)
            tm, tpm = mpf(t), mpf(tp)
            acc = mpf(0)
            if fixed:
                xn = [(x, wx * o2.G(tpm - x)) for x, wx in gl_panels(xpts, n, dps)]
                xf = [float(x) for x, _ in xn]
            for tau, wt in gl_panels(tpts, n, dps):
                ftau = float(tau)
                xlo = max(xlo_all, ftau - V_GAUSS * l)
                xhi = min(tp, ftau + V_GAUSS * l)
                if not xhi > xlo:
                    continue
                inner = mpf(0)
                if fixed:
                    for k in range(bisect.bisect_left(xf, xlo), bisect.bisect_right(xf, xhi)):
                        x, wg = xn[k]
                        inner += wg * mp.exp(-(((tau - x) / lm) ** 2))
                else:
                    xpts_r = make_points(xlo, xhi, [0.0, tp, ftau], sigma0, hx)
                    for x, wx in gl_panels(xpts_r, n, dps):
                        inner += wx * o2.G(tpm - x) * mp.exp(-(((tau - x) / lm) ** 2))
                acc += wt * o1.G(tm - tau) * inner
            total += ss * acc
    if cost_only:
        return cost if nonempty else None
    return total


# --------------------------------------------------------------------------------------
# Case definitions
# --------------------------------------------------------------------------------------


def crit_C(B, gap, side):
    """C = 2 sqrt(B (1 + side*gap)) rounded to a double."""
    with mp.workdps(60):
        return float(2 * mp.sqrt(mpf(B) * (1 + side * mpf(gap))))


def realised_gap(B, C):
    with mp.workdps(60):
        return mp.mpf(C) ** 2 / (4 * mpf(B)) - 1


def interleave(times, D):
    t, o = [], []
    for x in times:
        for d in range(D):
            t.append(float(x))
            o.append(d)
    return t, o


def mk(name, regime, notes, B, C, S, l, t, tp=None, D=None):
    D = len(B)
    tt, ot = interleave(t, D)
    if tp is None:
        tpp, otp = list(tt), list(ot)
    else:
        tpp, otp = interleave(tp, D)
    return {
        "name": name,
        "regime": regime,
        "notes": notes,
        "params": {
            "spring": [float(b) for b in B],
            "damper": [float(c) for c in C],
            "sensitivity": [[float(s) for s in row] for row in S],
            "lengthscale": [float(x) for x in l],
        },
        "t": tt,
        "tp": tpp,
        "outputs_t": ot,
        "outputs_tp": otp,
    }


def gapnote(B, C, label):
    return "%s; stored C = %r, exact realised C^2/(4B) - 1 = %s" % (
        label, C, mp.nstr(realised_gap(B, C), 6))


def cases():
    cs = []
    # 1. critical-damping gap sweep, B = 1, l = 1
    T1 = [0.0, 0.05, 0.7, 3.1, 10.0]
    gaps = ["1e-2", "1e-3", "1e-4", "1e-6", "1e-8", "1e-10", "1e-12", "1e-14"]
    for side, sname, reg in [(+1, "over", "near-critical over-damped"),
                             (-1, "under", "near-critical under-damped")]:
        for g in gaps:
            e = int(g.split("e")[1])
            C = crit_C(1, g, side)
            cs.append(mk("g_%s_1e%03d" % (sname, e), reg,
                         gapnote(1, C, "C^2 = 4B(1%s%s), B = 1, l = 1; t = 0 rows are exactly 0"
                                 % ("+" if side > 0 else "-", g)),
                         [1.0], [C], [[1.0]], [1.0], T1))
    cs.append(mk("g_critical", "critical", "C^2 = 4B exactly (B = 1, C = 2), l = 1; "
                 "t = 0 rows are exactly 0", [1.0], [2.0], [[1.0]], [1.0], T1))
    # 2. same sweep at B = 6.25, l = 0.3
    T2 = [0.1, 0.4, 1.3, 2.6, 5.1]
    for side, sname, reg in [(+1, "over", "near-critical over-damped"),
                             (-1, "under", "near-critical under-damped")]:
        for g in ["1e-5", "1e-9", "1e-13"]:
            e = int(g.split("e")[1])
            C = crit_C(6.25, g, side)
            cs.append(mk("gB6.25_l0.3_%s_1e%03d" % (sname, e), reg,
                         gapnote(6.25, C, "C^2 = 4B(1%s%s), B = 6.25, l = 0.3"
                                 % ("+" if side > 0 else "-", g)),
                         [6.25], [C], [[1.0]], [0.3], T2))
    # 3. D = 2 mixed near-critical / under-damped
    C0 = crit_C(2, "1e-11", +1)
    cs.append(mk("mixed_D2_Q1_nearcrit_1e-11", "mixed near-critical",
                 "output 0 near-critical over-damped C^2 = 4B(1+1e-11) (B = 2, realised gap %s), "
                 "output 1 under-damped (B = 3, C = 0.5); time-major interleaved"
                 % mp.nstr(realised_gap(2, C0), 6),
                 [2.0, 3.0], [C0, 0.5], [[1.2], [-0.7]], [1.5], [0.1, 1.0, 2.5, 5.1]))
    # 4. D = 2, Q = 2, both near critical
    Ca = crit_C(1, "1e-12", +1)
    Cb = crit_C(4, "1e-9", -1)
    cs.append(mk("nearcrit_D2_Q2", "near-critical",
                 "output 0 C^2 = 4B(1+1e-12) with B = 1 (realised gap %s), output 1 "
                 "C^2 = 4B(1-1e-9) with B = 4 (realised gap %s); time-major interleaved"
                 % (mp.nstr(realised_gap(1, Ca), 6), mp.nstr(realised_gap(4, Cb), 6)),
                 [1.0, 4.0], [Ca, Cb], [[1.0, 0.5], [-0.3, 0.8]], [0.7, 3.0],
                 [0.1, 0.8, 2.0, 3.5, 5.1]))
    # 5. tiny lengthscales
    cs.append(mk("tiny_l1e-4_D1", "tiny lengthscale", "l = 1e-4 (Gaussian ridge), under-damped",
                 [2.0], [1.0], [[1.0]], [1e-4], [0.1, 0.35, 1.1, 2.7, 5.1]))
    cs.append(mk("tiny_l1e-3_D2", "tiny lengthscale",
                 "l = 1e-3, output 0 over-damped, output 1 under-damped; interleaved",
                 [1.0, 5.0], [3.0, 1.0], [[1.0], [2.0]], [1e-3], [0.1, 1.0, 5.1]))
    cs.append(mk("tiny_l1e-3_D2_cross", "tiny lengthscale cross",
                 "l = 1e-3 cross-covariance with t - t' = -5e-4 and +1e-3 (ridge crossing); "
                 "params as tiny_l1e-3_D2",
                 [1.0, 5.0], [3.0, 1.0], [[1.0], [2.0]], [1e-3], [0.1, 1.0, 5.1],
                 tp=[0.1005, 0.999, 3.0]))
    # 6. large lengthscales
    cs.append(mk("large_l1e3_D1", "large lengthscale", "l = 1e3, under-damped",
                 [1.5], [1.0], [[1.0]], [1e3], [0.1, 0.6, 2.0, 5.1]))
    cs.append(mk("large_l1e4_D1", "large lengthscale", "l = 1e4, under-damped",
                 [1.5], [1.0], [[1.0]], [1e4], [0.1, 0.6, 2.0, 5.1]))
    cs.append(mk("large_l1e4_D2", "large lengthscale",
                 "l = 1e4, output 0 under-damped, output 1 over-damped (roots 1, 4); "
                 "S = [[1.0], [-0.6]] chosen here; interleaved",
                 [1.0, 4.0], [0.5, 5.0], [[1.0], [-0.6]], [1e4], [0.1, 0.6, 2.0, 5.1]))
    # 7. large times
    cs.append(mk("large_t_D1", "large times",
                 "t up to 1000, weakly damped (C = 0.3, decay 0.15, omega ~ 0.989), l = 2",
                 [1.0], [0.3], [[1.0]], [2.0], [0.5, 10.0, 100.0, 999.0, 1000.0]))
    # 8. heavy damping / spring
    T8 = [0.01, 0.1, 0.5, 1.0, 2.0]
    cs.append(mk("heavy_B1e4_C1e4", "heavy damping", "over-damped, roots ~1.0001 and ~9999",
                 [1e4], [1e4], [[1.0]], [1.0], T8))
    cs.append(mk("heavy_B1e4_C1_osc", "heavy spring",
                 "under-damped fast oscillation omega ~ 100, decay 0.5",
                 [1e4], [1.0], [[1.0]], [1.0], T8))
    cs.append(mk("heavy_B2.5e7_C1e4_critical", "critical heavy",
                 "exactly critical at large scale: C^2 = 1e8 = 4B, G(s) = s exp(-5000 s)",
                 [2.5e7], [1e4], [[1.0]], [1.0], T8))
    cs.append(mk("heavy_B1_C1e4_over", "heavy damping",
                 "strongly over-damped, roots ~1e-4 and ~1e4, l = 0.5",
                 [1.0], [1e4], [[1.0]], [0.5], T8))
    cs.append(mk("light_B4_C1e-5_osc", "light damping",
                 "lightly damped, omega ~ 2, decay 5e-6: the conjugate root pair sums to 1e-5",
                 [4.0], [1e-5], [[1.0]], [1.0], T8))
    T8_1 = [i / 8 for i in range(1, 9)]
    cs.append(mk("heavy_B1_C1e3_l4", "heavy damping",
                 "strongly over-damped, slow root ~1e-3, lengthscale 4 beyond t_max = 1",
                 [1.0], [1e3], [[1.0]], [4.0], T8_1))
    cs.append(mk("heavy_B1_C1e3_l25", "heavy damping",
                 "strongly over-damped, slow root ~1e-3, lengthscale 25 = 25 t_max",
                 [1.0], [1e3], [[1.0]], [25.0], T8_1))
    # 9. general D = 3, Q = 2 cross-covariance
    cs.append(mk("general_D3_Q2_cross", "general cross",
                 "toy-like scales, outputs under/under/over-damped; interleaved cross-covariance",
                 [3.0, 12.0, 1.0], [1.0, 2.0, 5.0], [[1.0, -0.5], [0.3, 0.8], [-1.2, 0.1]],
                 [1.0, 0.4], [0.1, 1.2, 3.3, 5.1], tp=[0.6, 2.0, 4.4]))
    # extra cross-covariance near critical
    Cx = crit_C(1, "1e-12", -1)
    cs.append(mk("g_under_1e-12_cross", "near-critical cross",
                 gapnote(1, Cx, "C^2 = 4B(1-1e-12), B = 1, l = 1, cross-covariance"),
                 [1.0], [Cx], [[1.0]], [1.0], [0.05, 0.7, 3.1, 10.0], tp=[0.3, 2.0, 6.5]))
    return cs


# --------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------


def choose_check_entries(case, K, budgets=(2.0e6, 1.7e6, 5e5, 5e5)):
    """A few entries for method B: largest |K|, an off-diagonal / cross-output entry,
    the smallest-time entry, the largest |t - t'|; skipping too expensive ones (cost in
    integrand evaluations; the first two may cost more) and entries outside B's
    truncated region (negligible entries)."""
    n, m = len(case["t"]), len(case["tp"])
    nz = [(i, j) for i in range(n) for j in range(m)
          if case["t"][i] > 0 and case["tp"][j] > 0 and K[i][j] != 0]
    if is_symmetric(case):
        nz = [(i, j) for (i, j) in nz if i <= j]
    cost = {}

    def c(e):
        if e not in cost:
            cost[e] = method_B_entry(case, e[0], e[1], cost_only=True)
        return cost[e]

    cands = []
    cands.append(max(nz, key=lambda e: abs(K[e[0]][e[1]])))
    cross = [e for e in nz if case["outputs_t"][e[0]] != case["outputs_tp"][e[1]]]
    if cross:
        cands.append(max(cross, key=lambda e: abs(K[e[0]][e[1]])))
    off = [e for e in nz if case["t"][e[0]] != case["tp"][e[1]]]
    if off:
        cands.append(max(off, key=lambda e: abs(K[e[0]][e[1]])))
        cands.append(max(off, key=lambda e: abs(case["t"][e[0]] - case["tp"][e[1]])))
    cands.append(min(nz, key=lambda e: case["t"][e[0]] + case["tp"][e[1]]))
    # fill with cheapest remaining
    cands += sorted(nz, key=lambda e: c(e) if c(e) is not None else float("inf"))
    out = []
    for e in cands:
        if e in out or c(e) is None:
            continue
        if c(e) <= budgets[len(out)]:
            out.append(e)
        if len(out) >= len(budgets):
            break
    return out


def fl(x):
    return float(x)


def method_text():
    a1, a2 = CFG_A1, CFG_A2
    return (
        "A (stored): mpmath; inner integral over x in closed form (erf/erfc of complex "
        "argument, erfc used on Re >= 0 only so every exp(P) erfc(z) is bounded; exact "
        "critical damping via -d/dg of the same closed form) at %d digits; outer integral over "
        "tau by mpmath.quad tanh-sinh at %d digits on breakpoints at 0, t, t', geometric "
        "grading (ratio %g) from the smallest scale min(l, 1/|g|), spacing <= one period of "
        "the fastest oscillation where the integrand matters, integrand normalised by a "
        "coarse estimate, bisection where the tanh-sinh error estimate exceeds %g. "
        "A1 (comparison, all entries): the same at %d/%d digits with every interval split at "
        "0.4142 (different nodes). B (entries in 'crosscheck'): composite Gauss-Legendre "
        "(%d nodes/panel, own Legendre nodes, 32 digits) on the raw 2-D integrand "
        "G_d(t-tau) G_d'(t'-x) exp(-(tau-x)^2/l^2) with G evaluated directly from its roots, "
        "region truncated at |tau-x| <= %g l and s <= %g/decay rate. "
        "abs_accuracy = max(max|A1-A2|, max|A-B|, tanh-sinh error estimate, 2^-52 max|K|)"
        % (a2["inner_dps"], a2["outer_dps"], GRADE, a2["rtol"], a1["outer_dps"],
           a1["inner_dps"], B_NODES, V_GAUSS, T_DECAY))


def run_case(case, do_B=True):
    t0 = time.time()
    name = case["name"]
    log("%s: start (%dx%d)" % (name, len(case["t"]), len(case["tp"])))
    r1, s1 = compute_A(case, CFG_A1)
    log("%s: A1 done in %.1fs %s" % (name, time.time() - t0, s1))
    t1 = time.time()
    r2, s2 = compute_A(case, CFG_A2)
    log("%s: A2 done in %.1fs %s" % (name, time.time() - t1, s2))
    K1 = full_matrix(case, r1)
    K2 = full_matrix(case, r2)
    n, m = len(case["t"]), len(case["tp"])
    maxK = max(abs(fl(K2[i][j])) for i in range(n) for j in range(m))
    d12 = 0.0
    rel12 = 0.0
    for k in r2:
        d = abs(fl(r1[k][0] - r2[k][0]))
        d12 = max(d12, d)
        if r2[k][0] != 0:
            rel12 = max(rel12, d / abs(fl(r2[k][0])))
    qerr = max([fl(v[1]) for v in r2.values()] + [0.0])
    # symmetry check: one off-diagonal entry integrated the other way round
    symchk = None
    if is_symmetric(case):
        off = [(i, j) for (i, j) in r2 if i < j and K2[i][j] != 0]
        if off:
            e = max(off, key=lambda e: abs(fl(K2[e[0]][e[1]])))
            rs, _ = compute_A(case, CFG_A1, pairs=[e], swap=True)
            symchk = {"i": e[0], "j": e[1], "K_swapped_roles": fl(rs[e][0]),
                      "abs_diff": abs(fl(rs[e][0] - K2[e[0]][e[1]]))}
    checks = []
    dB = 0.0
    if do_B:
        t2 = time.time()
        for (i, j) in choose_check_entries(case, K2):
            tb = time.time()
            vb = method_B_entry(case, i, j)
            diff = abs(fl(vb - K2[i][j]))
            dB = max(dB, diff)
            checks.append({"i": i, "j": j, "K": fl(K2[i][j]), "K_B": fl(vb), "abs_diff": diff,
                           "rel_diff": diff / abs(fl(K2[i][j])) if K2[i][j] != 0 else None})
            log("%s: B(%d,%d) |A-B| = %.2e (rel %.2e, %.1fs)" % (
                name, i, j, diff, checks[-1]["rel_diff"] or 0, time.time() - tb))
        log("%s: B done in %.1fs" % (name, time.time() - t2))
    floor = 2.0 ** -52 * maxK
    absacc = max(d12, dB, floor, qerr)
    # elementwise: quadrature agreement (and B where checked) plus rounding of the double
    relel = 0.0
    bdiff = {(c["i"], c["j"]): c["abs_diff"] for c in checks}
    for k in r2:
        if r2[k][0] != 0:
            e = max(abs(fl(r1[k][0] - r2[k][0])), bdiff.get(k, 0.0))
            relel = max(relel, e / abs(fl(r2[k][0])) + 2.0 ** -53)
    out = dict(case)
    out["K"] = [[fl(K2[i][j]) for j in range(m)] for i in range(n)]
    out["method"] = method_text()
    out["abs_accuracy"] = absacc
    out["convention"] = CONVENTION
    out["max_abs_K"] = maxK
    out["abs_accuracy_over_maxK"] = absacc / maxK if maxK else None
    out["quad_self_agreement_A1_A2"] = d12
    out["quad_self_agreement_rel_elementwise"] = rel12
    out["rel_accuracy_elementwise"] = relel
    out["mp_quad_error_estimate"] = qerr
    out["crosscheck"] = checks
    out["crosscheck_max_abs_diff"] = dB
    if symchk:
        out["symmetry_check"] = symchk
    out["generator"] = "crates/lfm-kernel/scripts/quadrature.py"
    out["runtime_seconds"] = round(time.time() - t0, 1)
    log("%s: done in %.1fs  max|K| = %.3e  |A1-A2| = %.2e  |A-B| = %.2e  acc/max|K| = %.2e" % (
        name, time.time() - t0, maxK, d12, dB, absacc / maxK if maxK else 0))
    return out


def write_fixture(out, outdir):
    os.makedirs(outdir, exist_ok=True)
    path = os.path.join(outdir, out["name"] + ".json")
    keys = ["name", "regime", "notes", "params", "t", "tp", "outputs_t", "outputs_tp", "K",
            "method", "abs_accuracy", "convention"]
    ordered = {k: out[k] for k in keys}
    for k in out:
        if k not in ordered:
            ordered[k] = out[k]
    with open(path, "w") as fh:
        json.dump(ordered, fh, indent=1)
        fh.write("\n")
    return path


def _job(args):
    case, outdir, do_B = args
    out = run_case(case, do_B=do_B)
    path = write_fixture(out, outdir)
    return out["name"], path, out["abs_accuracy"], out["max_abs_K"], out["runtime_seconds"], \
        out["quad_self_agreement_A1_A2"], out["crosscheck_max_abs_diff"]


def check_file(path):
    with open(path) as fh:
        fx = json.load(fh)
    case = {k: fx[k] for k in ["name", "params", "t", "tp", "outputs_t", "outputs_tp"]}
    t0 = time.time()
    r, _ = compute_A(case, CFG_A1)
    K = full_matrix(case, r)
    n, m = len(fx["t"]), len(fx["tp"])
    diff = max(abs(fl(K[i][j]) - fx["K"][i][j]) for i in range(n) for j in range(m))
    maxK = max(abs(v) for row in fx["K"] for v in row)
    # A1 differs from the stored (rounded) A2 by at most |A1-A2| + half an ulp
    ok = diff <= fx["abs_accuracy"] + 2.0 ** -53 * maxK and diff <= 1e-14 * maxK
    # the stored matrix must itself be symmetric when it should be
    if is_symmetric(case):
        ok = ok and all(fx["K"][i][j] == fx["K"][j][i] for i in range(n) for j in range(m))
    # the stored case definition must match the generator's table (when present)
    defs = {c["name"]: c for c in cases()}
    same = None
    if fx["name"] in defs:
        c = defs[fx["name"]]
        same = all(c[k] == fx[k] for k in ["params", "t", "tp", "outputs_t", "outputs_tp"])
        ok = ok and same
    return fx["name"], ok, diff, maxK, fx["abs_accuracy"], same, time.time() - t0


def _check_job(path):
    return check_file(path)


def select(cs, only):
    if not only:
        return cs
    sel = [c for c in cs if c["name"] in only]
    if not sel:
        sel = [c for c in cs if any(o in c["name"] for o in only)]
    return sel


def selftest():
    """erfc_c against mpmath.erfc, and the closed-form J against mpmath.quad of the raw
    x-integral, at a sample of points/parameters."""
    import random
    random.seed(7)
    ok = True
    for dps in (CFG_A1["inner_dps"], CFG_A2["inner_dps"]):
        with mp.workdps(dps):
            worst = mpf(0)
            for k in range(400):
                r = random.uniform(0.5, 17.0)
                th = random.uniform(-1.5708, 1.5708)
                if k % 8 == 0:
                    th = random.choice([-1, 1]) * random.uniform(1.55, 1.5708)
                if k % 8 == 1:
                    th = random.uniform(-1e-7, 1e-7)
                z = mpc(mpf(r) * mp.cos(th), mpf(r) * mp.sin(th))
                a = erfc_c(z)
                with mp.workdps(dps + 30):
                    b = mp.erfc(z)
                worst = max(worst, abs(a - b) / abs(b))
            good = worst < 8 * mp.eps
            ok = ok and good
            print("erfc_c at %d digits: max rel err %s (eps %s) %s" % (
                dps, mp.nstr(worst, 3), mp.nstr(mp.eps, 3), "OK" if good else "FAIL"))
    dps = CFG_A1["inner_dps"]
    worst, where = 0.0, None
    for (B, C) in [(1.0, 2.0), (1.0, 2.2), (1e4, 1.0), (2.5e7, 1e4), (1.0, 1e4),
                   (1.0, crit_C(1, "1e-12", -1))]:
        for l in [1e-2, 1.0, 30.0]:
            for (tp, tau) in [(0.7, 0.2), (0.7, 1.5), (3.1, 3.1)]:
                o = Output(B, C, dps)
                with mp.workdps(dps):
                    a = o.J(mpf(tp), mpf(l), mpf(tau))
                with mp.workdps(30):
                    o2 = Output(B, C, 40)
                    feats = [0.0, tp] + [min(tp, max(0.0, tau + k * l)) for k in (-3, -1, 0, 1, 3)]
                    gmax = max(float(g) for g in o2.gabs)
                    pts = make_points(0.0, tp, feats, min(l, 1 / gmax), 4.0 / gmax)
                    b = mp.quad(lambda x: o2.G(mpf(tp) - x) * mp.exp(-((tau - x) / mpf(l)) ** 2),
                                [mpf(p) for p in pts])
                err = float(abs(a - b) / max(abs(b), mpf(10) ** -300))
                if err > worst:
                    worst, where = err, (B, C, l, tp, tau)
    good = worst < 1e-22
    ok = ok and good
    print("closed-form J vs mpmath.quad (30 digits): max rel err %.2e at (B, C, l, t', tau) = %s "
          "%s" % (worst, where, "OK" if good else "FAIL"))
    return 0 if ok else 1


README_HEAD = """# Kernel ground-truth fixtures

Independent high-precision reference values of the second-order LFM covariance
`K[i][j] = cov(y_{outputs_t[i]}(t[i]), y_{outputs_tp[j]}(tp[j]))`, noise-free, in the same JSON
layout as `../shared/vectors/kernel/quadrature/c*.json`: `name`, `regime`, `notes`, `params`
(`spring` = B, `damper` = C, `sensitivity` = S (D x Q), `lengthscale` (Q)), `t`, `tp`,
`outputs_t`, `outputs_tp` (0-based, time-major interleaved for D > 1), `K`, `method`,
`abs_accuracy`, `convention`.  Extra keys: `max_abs_K`, `abs_accuracy_over_maxK`,
`quad_self_agreement_A1_A2`, `rel_accuracy_elementwise`, `mp_quadrature_error_estimate`,
`crosscheck` (the entries recomputed by method B), `symmetry_check`, `runtime_seconds`.

Convention: `y_d'' + C_d y_d' + B_d y_d = sum_q S[d][q] u_q`, `y_d(0) = y_d'(0) = 0` (unit mass),
`u_q` independent GPs with covariance `exp(-(t-t')^2 / l_q^2)` (unit variance, `l^2` not `2 l^2`).
Compare with an absolute tolerance relative to `max|K|` (`abs_accuracy` is an absolute bound;
tiny-time and far-apart entries are small).  For the critical-gap files, `C` is the double
nearest to `2 sqrt(B (1 +- gap))` and the truth is for exactly that double (the realised gap
is given in `notes`).

## How they were made

    python3 crates/lfm-kernel/scripts/quadrature.py            # all files, ~%(mins)s min on 2 cores
    python3 crates/lfm-kernel/scripts/quadrature.py --only NAME
    python3 crates/lfm-kernel/scripts/quadrature.py --check    # recompute every file (method A1)
    python3 crates/lfm-kernel/scripts/quadrature.py --selftest # erfc / closed-form checks

Only `mpmath` (1.3) is needed.  Method (details in the script's docstring):

* **A (stored)**: the inner integral over `x` in closed form, per root `g` of the inner
  output, `(l sqrt(pi)/2) exp(P) [erf(z1) - erf(z0)]` written with `erfc` on `Re >= 0` only
  (every `exp(P) erfc(z)` bounded, no cancellation other than the true one), at
  %(in2)d digits (mpmath has no overflow); under-damped roots as a conjugate pair, exact
  critical damping as `-d/dg` of the same closed form.  The outer integral over `tau` by
  `mpmath.quad` (tanh-sinh) at %(out2)d digits on breakpoints at `0`, `t`, `t'`, geometric
  grading from the smallest scale `min(l, 1/|g|)` and at most one oscillation period per
  interval, normalised integrand, bisection on the tanh-sinh error estimate.
* **A1 (comparison, every entry)**: the same at %(out1)d/%(in1)d digits on a grid with every
  interval split (all nodes different).
* **B (cross-check, up to 4 entries per file)**: composite Gauss-Legendre (24 nodes/panel,
  32 digits) of the raw 2-D integrand `G_d(t-tau) G_d'(t'-x) exp(-(tau-x)^2/l^2)` with `G`
  evaluated directly from its roots — no error functions at all.
* `abs_accuracy = max(max|A1-A2|, max|A-B|, tanh-sinh error estimate, 2^-52 max|K|)`.
  %(dominant)s

Further checks done while writing the generator: `--selftest` (the lattice-Taylor `erfc`
agrees with `mpmath.erfc` to the working precision; the closed-form inner integral agrees
with `mpmath.quad` of the raw x-integral); method B converges to A as its node count grows
(e.g. `tiny_l1e-3_D2_cross` K[4][0]: relative 2.7e-15, 9.0e-22, 3.8e-27 with 16, 24, 32 nodes
per panel); symmetric files are exactly symmetric, positive semi-definite to rounding, and
`symmetry_check` (one entry recomputed with the closed form in the other variable) agrees to
~1e-23 max|K|; `g_over_1e-04.json` has the same parameters as
`../shared/vectors/kernel/quadrature/c13_nearcrit_over_1e-4.json` (computed elsewhere,
independently) and agrees with it bit for bit; `large_l1e4_D1` matches the l -> infinity
limit (product of step responses) to 2e-7 relative, as expected for t/l ~ 5e-4.

## Files

| file | regime | size | max\|K\| | abs_accuracy | acc / max\|K\| | \|A1-A2\| / max\|K\| | \|A-B\| / max\|K\| (entries) | time [s] |
|---|---|---|---|---|---|---|---|---|
"""


def write_readme(outdir):
    files = sorted(f for f in os.listdir(outdir) if f.endswith(".json"))
    rows = []
    total = 0.0
    worst = 0.0
    accs = []
    names = []
    for f in files:
        with open(os.path.join(outdir, f)) as fh:
            fx = json.load(fh)
        mk_ = fx.get("max_abs_K") or max(abs(v) for r in fx["K"] for v in r)
        rt = fx.get("runtime_seconds", 0.0)
        total += rt
        worst = max(worst, fx["abs_accuracy"] / mk_)
        accs.append((fx["abs_accuracy"], mk_))
        names.append(f)
        rows.append("| `%s` | %s | %dx%d | %.3e | %.2e | %.2e | %.1e | %.1e (%d) | %.0f |" % (
            f, fx["regime"], len(fx["t"]), len(fx["tp"]), mk_, fx["abs_accuracy"],
            fx["abs_accuracy"] / mk_, fx.get("quad_self_agreement_A1_A2", float("nan")) / mk_,
            fx.get("crosscheck_max_abs_diff", float("nan")) / mk_, len(fx.get("crosscheck", [])),
            rt))
    if all(abs(fx_acc - 2.0 ** -52 * m_) <= 1e-3 * fx_acc for fx_acc, m_ in accs):
        dominant = ("In every file the last term (rounding of the stored doubles) dominates: "
                    "the quadrature itself agrees to far better than 1e-16 max|K|.")
    else:
        dominant = ("The last term (rounding of the stored doubles) dominates except in: " +
                    ", ".join("`%s`" % n for (n, (a_, m_)) in zip(names, accs)
                              if abs(a_ - 2.0 ** -52 * m_) > 1e-3 * a_) + ".")
    head = README_HEAD % {"mins": "%d" % max(1, round(total / 2 / 60)), "dominant": dominant,
                          "in2": CFG_A2["inner_dps"], "out2": CFG_A2["outer_dps"],
                          "in1": CFG_A1["inner_dps"], "out1": CFG_A1["outer_dps"]}
    tail = ("\n%d files; largest abs_accuracy / max|K| = %.2e; summed single-case run time "
            "%.0f s.\n" % (len(files), worst, total))
    with open(os.path.join(outdir, "README.md"), "w") as fh:
        fh.write(head + "\n".join(rows) + "\n" + tail)
    return os.path.join(outdir, "README.md")


ORDER = ["large_t_D1", "general_D3_Q2_cross", "tiny_l1e-3_D2_cross", "tiny_l1e-3_D2",
         "heavy_B1e4_C1_osc", "tiny_l1e-4_D1", "nearcrit_D2_Q2", "heavy_B2.5e7_C1e4_critical",
         "heavy_B1_C1e4_over", "heavy_B1e4_C1e4", "mixed_D2_Q1_nearcrit_1e-11",
         "light_B4_C1e-5_osc", "heavy_B1_C1e3_l4", "heavy_B1_C1e3_l25"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", action="append", default=[],
                    help="case name (exact, else substring); repeatable")
    ap.add_argument("--check", action="store_true",
                    help="re-verify existing fixture files instead of generating")
    ap.add_argument("--list", action="store_true", help="list the cases")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--outdir", default=FIXDIR)
    ap.add_argument("--no-crosscheck", action="store_true", help="skip method B")
    ap.add_argument("--selftest", action="store_true",
                    help="check erfc and the closed-form inner integral, then exit")
    ap.add_argument("--readme", action="store_true",
                    help="only rewrite README.md from the fixture files")
    args = ap.parse_args()
    cs = cases()
    if args.list:
        for c in cs:
            print(c["name"])
        return 0
    if args.selftest:
        return selftest()
    if args.readme:
        log("wrote %s" % write_readme(args.outdir))
        return 0
    t0 = time.time()
    if args.check:
        files = sorted(f for f in os.listdir(args.outdir) if f.endswith(".json"))
        if args.only:
            names = [os.path.splitext(f)[0] for f in files]
            keep = [n for n in names if n in args.only] or \
                [n for n in names if any(o in n for o in args.only)]
            files = [n + ".json" for n in keep]
        paths = [os.path.join(args.outdir, f) for f in files]
        bad = 0
        with Pool(max(1, args.jobs)) as pool:
            for name, ok, diff, maxK, acc, same, dt in pool.imap_unordered(_check_job, paths):
                bad += not ok
                print("%-34s %s  |K-K_A1| = %.2e  (%.1e of max|K|, abs_accuracy %.1e, "
                      "params match table: %s)  %.1fs" % (
                          name, "OK  " if ok else "FAIL", diff, diff / maxK if maxK else 0,
                          acc, same, dt))
                sys.stdout.flush()
        log("check finished in %.1fs, %d failure(s)" % (time.time() - t0, bad))
        return 1 if bad else 0
    sel = select(cs, args.only)
    if not sel:
        log("no case matches %s" % args.only)
        return 2
    # heavy cases first for load balance
    # expensive cases first for load balance
    sel.sort(key=lambda c: ORDER.index(c["name"]) if c["name"] in ORDER else len(ORDER))
    jobs = [(c, args.outdir, not args.no_crosscheck) for c in sel]
    results = []
    with Pool(max(1, args.jobs)) as pool:
        for r in pool.imap_unordered(_job, jobs):
            results.append(r)
            log("wrote %s" % r[1])
    if not args.only:
        log("wrote %s" % write_readme(args.outdir))
    print("%-34s %11s %11s %11s %11s %11s %8s" % (
        "name", "abs_acc", "max|K|", "acc/max|K|", "|A1-A2|", "|A-B|", "time_s"))
    for name, path, acc, maxK, rt, d12, dB in sorted(results):
        print("%-34s %11.2e %11.3e %11.2e %11.2e %11.2e %8.1f" % (
            name, acc, maxK, acc / maxK if maxK else 0, d12, dB, rt))
    log("all done in %.1fs" % (time.time() - t0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
