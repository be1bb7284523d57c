#!/usr/bin/env python3
"""40-digit probes of the kernel near critical damping, in the fixtures' JSON layout.

    python3 crates/lfm-kernel/scripts/near_critical_probes.py OUTDIR [--jobs 2]

One output (S = 1), five times `t_max x (0.1, 0.3, 0.5, 0.7, 1)`, `C^2 = 4B(1 +- gap)` with
gaps 0, 1e-8, 1e-4, 2.5e-3 and 1e-2 on both sides (`|delta| / a` = 0 ... 0.1: the contour rule
and the explicit rule near its switch), lengthscales 0.01, 1 and 25 x t_max; springs 1e-3 ... 1e4
at t_max = 5.1 and 0.01, 1, 100 at t_max = 1 (270 files, about 20 minutes on 2 cores; files
already in OUTDIR are skipped). Ground truth by method A of `quadrature.py` (without the
method-B cross-check). To compare the kernel with them, copy the files into
`crates/lfm-kernel/tests/fixtures/` and run
`cargo test --release -p hmmlfm-lfm-kernel --test vectors matches_every_own -- --nocapture`
(it prints every file's error), then remove them again: the slow outputs among them
(`a t_max < 0.5`) are beyond the kernel's accuracy target (docs/numerics.md, *Accuracy*).
"""
import argparse
import math
import os
import sys
from multiprocessing import Pool

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import quadrature as q  # noqa: E402

GAPS = [(0.0, 1), (1e-8, 1), (1e-8, -1), (1e-4, 1), (1e-4, -1), (2.5e-3, 1), (2.5e-3, -1),
        (1e-2, 1), (1e-2, -1)]
SPRINGS = {5.1: [1e-3, 0.01, 0.1, 1.0, 6.25, 100.0, 1e4], 1.0: [0.01, 1.0, 100.0]}
LENGTHSCALES = [0.01, 1.0, 25.0]


def job(args):
    outdir, name, b, c, l, times = args
    case = q.mk(name, "near-critical probe", "C^2 = 4B(1 +- gap), see near_critical_probes.py",
                [b], [c], [[1.0]], [l], times)
    return q.write_fixture(q.run_case(case, do_B=False), outdir)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("outdir")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    args = ap.parse_args()
    jobs = []
    for t_max, springs in SPRINGS.items():
        times = [t_max * f for f in (0.1, 0.3, 0.5, 0.7, 1.0)]
        for b in springs:
            for gap, side in GAPS:
                c = 2.0 * math.sqrt(b * (1.0 + side * gap))
                for lr in LENGTHSCALES:
                    name = "p_t%g_B%g_g%s%g_l%g" % (t_max, b, "+" if side > 0 else "-", gap, lr)
                    if not os.path.exists(os.path.join(args.outdir, name + ".json")):
                        jobs.append((args.outdir, name, b, c, lr * t_max, times))
    print("%d probes to compute" % len(jobs), flush=True)
    with Pool(max(1, args.jobs)) as pool:
        for path in pool.imap_unordered(job, jobs):
            print(path, flush=True)


if __name__ == "__main__":
    main()
