#!/usr/bin/env python3
"""Compare forward-backward and Viterbi speed and results with hmmlearn (not part of CI).

Creates a throwaway virtual environment with hmmlearn and numpy, generates Gaussian data from a
fixed model (K=8 states, D=4, T=1e5, full covariances), times hmmlearn (implementation "log"
and "scaling") and this crate (examples/hmmlearn_compare.rs, with RAYON_NUM_THREADS=1 and 2),
checks that the log-likelihoods agree to 1e-8 relative and the Viterbi paths are identical,
and prints the medians and the speed ratios.

    python3 crates/hmm/benches/compare_hmmlearn.py [--repeats 9] [--write-results FILE]

Every timing (ours and hmmlearn's) includes the evaluation of the emission log-likelihoods:
hmmlearn `score_samples` (forward-backward and posteriors) against our
`posteriors(.., Pairwise::None)`, `score` (forward only) against `score`, `decode` against
`viterbi`. BLAS/OpenMP threads are pinned to 1.
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VENV = Path("/tmp/hmmlfm-bench-venv")
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent.parent  # workspace root
K, D, T = 8, 4, 100_000
SEED = 12345


def ensure_venv():
    """Re-execute inside a venv that has hmmlearn and numpy."""
    if os.environ.get("HMMLFM_BENCH_IN_VENV") == "1":
        return
    py = VENV / "bin" / "python"
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "--quiet", "hmmlearn", "numpy"],
                       check=True)
    env = dict(os.environ, HMMLFM_BENCH_IN_VENV="1")
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"
    os.execve(str(py), [str(py), __file__, *sys.argv[1:]], env)


def make_model(np):
    rng = np.random.default_rng(SEED)
    pi = rng.dirichlet(np.ones(K))
    a = 0.7 * np.eye(K) + 0.3 * rng.dirichlet(np.ones(K), size=K)
    means = rng.normal(0.0, 3.0, size=(K, D))
    covs = []
    for _ in range(K):
        b = rng.normal(0.0, 1.0, size=(D, D))
        covs.append(b @ b.T / D + 0.3 * np.eye(D))
    return pi, a, means, np.array(covs)


def median_ms(f, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    times.sort()
    return times[len(times) // 2]


def write_model(path, pi, a, means, covs):
    with open(path, "w") as f:
        f.write(f"{K} {D}\n")
        f.write(" ".join(repr(float(x)) for x in pi) + "\n")
        for row in a:
            f.write(" ".join(repr(float(x)) for x in row) + "\n")
        for row in means:
            f.write(" ".join(repr(float(x)) for x in row) + "\n")
        for c in covs:
            for row in c:
                f.write(" ".join(repr(float(x)) for x in row) + "\n")


def run_ours(model_path, data_path, repeats, threads, path_out):
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    cmd = ["cargo", "run", "--quiet", "--release", "-p", "hmmlfm-hmm", "--example",
           "hmmlearn_compare", "--", str(model_path), str(data_path), str(repeats),
           str(path_out)]
    out = subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, text=True)
    res = {}
    for line in out.stdout.splitlines():
        key, value = line.split()
        res[key] = float(value)
    return res


def main():
    ensure_venv()
    import numpy as np
    import hmmlearn
    from hmmlearn import hmm

    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--write-results", type=Path, default=None)
    args = parser.parse_args()

    pi, a, means, covs = make_model(np)
    models = {}
    for impl in ("log", "scaling"):
        m = hmm.GaussianHMM(n_components=K, covariance_type="full", implementation=impl,
                            init_params="", params="")
        m.startprob_, m.transmat_, m.means_, m.covars_ = pi, a, means, covs
        models[impl] = m
    x, _ = models["log"].sample(T, random_state=SEED)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_model(tmp / "model.txt", pi, a, means, covs)
        np.savetxt(tmp / "data.txt", x, fmt="%.17g")
        # Build once so that compilation is not timed.
        subprocess.run(["cargo", "build", "--quiet", "--release", "-p", "hmmlfm-hmm",
                        "--example", "hmmlearn_compare"], cwd=ROOT, check=True)
        ours = {t: run_ours(tmp / "model.txt", tmp / "data.txt", args.repeats, t,
                            tmp / f"path{t}.txt") for t in (1, 2)}
        our_path = np.loadtxt(tmp / "path1.txt", dtype=int)
        our_path2 = np.loadtxt(tmp / "path2.txt", dtype=int)

    theirs = {}
    for impl, m in models.items():
        ll, _ = m.score_samples(x)
        vlp, vpath = m.decode(x, algorithm="viterbi")
        theirs[impl] = {
            "log_likelihood": ll,
            "viterbi_log_probability": vlp,
            "path": vpath,
            "fb_ms": median_ms(lambda: m.score_samples(x), args.repeats),
            "score_ms": median_ms(lambda: m.score(x), args.repeats),
            "viterbi_ms": median_ms(lambda: m.decode(x, algorithm="viterbi"), args.repeats),
        }

    lines = []
    say = lines.append
    say(f"hmmlearn {hmmlearn.__version__}, numpy {np.__version__}; K={K}, D={D}, T={T}, "
        f"full covariances; median of {args.repeats} runs, milliseconds, "
        "each including the emission log-likelihoods")
    ok = True
    ref = theirs["log"]["log_likelihood"]
    for name, val in [("hmmlearn scaling", theirs["scaling"]["log_likelihood"]),
                      ("ours score (1 thread)", ours[1]["log_likelihood"]),
                      ("ours forward-backward (1 thread)", ours[1]["fb_log_likelihood"]),
                      ("ours score (2 threads)", ours[2]["log_likelihood"])]:
        rel = abs(val - ref) / abs(ref)
        ok &= rel <= 1e-8
        say(f"- log p(Y): {name} {val:.12f} vs hmmlearn log {ref:.12f}: relative difference "
            f"{rel:.2e} ({'ok' if rel <= 1e-8 else 'FAIL'})")
    vref = theirs["log"]["viterbi_log_probability"]
    vrel = abs(ours[1]["viterbi_log_probability"] - vref) / abs(vref)
    same_path = bool(np.array_equal(our_path, theirs["log"]["path"])
                     and np.array_equal(our_path2, our_path))
    ok &= vrel <= 1e-8 and same_path
    say(f"- Viterbi: log-probability relative difference {vrel:.2e}; identical paths: {same_path}")
    say("")
    say("| operation | hmmlearn log | hmmlearn scaling | ours, 1 thread | ours, 2 threads "
        "| log / ours(1) | scaling / ours(1) |")
    say("|---|---|---|---|---|---|---|")
    for op, key, our_key in [("forward-backward (posteriors)", "fb_ms", "fb_ms"),
                             ("forward only (score)", "score_ms", "score_ms"),
                             ("Viterbi", "viterbi_ms", "viterbi_ms")]:
        hl, hs = theirs["log"][key], theirs["scaling"][key]
        o1, o2 = ours[1][our_key], ours[2][our_key]
        say(f"| {op} | {hl:.1f} | {hs:.1f} | {o1:.1f} | {o2:.1f} | {hl / o1:.1f}x "
            f"| {hs / o1:.1f}x |")
    say(f"| forward-backward + summed xi (ours only) | | | {ours[1]['fb_xi_ms']:.1f} "
        f"| {ours[2]['fb_xi_ms']:.1f} | | |")
    say(f"| emission log-likelihoods alone (ours only) | | | {ours[1]['emission_ms']:.1f} "
        f"| {ours[2]['emission_ms']:.1f} | | |")
    say("")
    say("Notes: hmmlearn `score_samples` is compared with our `posteriors(.., Pairwise::None)` "
        "(log p(Y) and the posteriors gamma, no pairwise posteriors); our EM E-step also sums "
        "xi (row 'forward-backward + summed xi'). For a single sequence only the emission "
        "evaluation runs in parallel (rayon), so a second thread changes little; fitting many "
        "sequences runs the E-step over sequences in parallel.")
    text = "\n".join(lines)
    print(text)
    if args.write_results:
        cpu = "unknown CPU"
        try:
            for line in open("/proc/cpuinfo"):
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
        except OSError:
            pass
        header = ("# crates/hmm against hmmlearn\n\n"
                  f"Measured by `python3 crates/hmm/benches/compare_hmmlearn.py --repeats "
                  f"{args.repeats} --write-results {args.write_results}` on {cpu} "
                  f"({os.cpu_count()} cores), one run (all figures below are from it).\n\n")
        args.write_results.write_text(header + text + "\n")
    if not ok:
        print("MISMATCH", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
