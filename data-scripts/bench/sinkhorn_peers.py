"""Sinkhorn peers for `crates/network/benches/sinkhorn_vs_libtorch.rs`, run as children of
the bench on the matrices it writes:

  python sinkhorn_peers.py torch SCORES N DTYPE ITERS REPS OUT   # PyTorch, SuperGlue's code
  python sinkhorn_peers.py pot   SCORES N ITERS REPS OUT         # POT's exp-domain sinkhorn

SCORES holds the n x n scores as little-endian f64. `torch` runs SuperGlue's
`log_optimal_transport` (slack row and column, dustbin score 1) under `torch.no_grad()`
with 2 intra-op threads and writes the plan `exp(log P)` to OUT; `pot` runs `ot.sinkhorn`
(no slack, uniform marginals, cost `-S`, regularization 1, so the kernel is `exp(S)`; numpy,
f64) for ITERS iterations with the stopping test off and writes its plan. Each prints
`RESULT time_s=...`, the best of REPS runs.
"""

import sys
import time

import numpy as np


def log_optimal_transport(torch, scores, alpha, iters):
    m, n = scores.shape
    one = scores.new_tensor(1)
    ms, ns = (m * one).to(scores), (n * one).to(scores)
    bins0 = alpha.expand(m, 1)
    bins1 = alpha.expand(1, n)
    alpha = alpha.expand(1, 1)
    couplings = torch.cat([torch.cat([scores, bins0], -1), torch.cat([bins1, alpha], -1)], 0)
    norm = -(ms + ns).log()
    log_mu = torch.cat([norm.expand(m), ns.log()[None] + norm])
    log_nu = torch.cat([norm.expand(n), ms.log()[None] + norm])
    u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - torch.logsumexp(couplings + v.unsqueeze(0), dim=1)
        v = log_nu - torch.logsumexp(couplings + u.unsqueeze(1), dim=0)
    return couplings + u.unsqueeze(1) + v.unsqueeze(0) - norm


def best_of(reps, run):
    best, out = float("inf"), None
    for _ in range(reps):
        out = None
        start = time.perf_counter()
        out = run()
        best = min(best, time.perf_counter() - start)
    return best, out


def main(argv):
    mode = argv[1]
    if mode == "torch":
        import torch

        path, n, dtype, iters, reps, out = argv[2:8]
        n, iters, reps = int(n), int(iters), int(reps)
        torch.set_num_threads(2)
        kind = torch.float64 if dtype == "f64" else torch.float32
        scores = torch.from_numpy(np.fromfile(path, dtype="<f8").reshape(n, n)).to(kind)
        alpha = torch.tensor(1.0, dtype=kind)
        with torch.no_grad():
            best, plan = best_of(
                reps, lambda: log_optimal_transport(torch, scores, alpha, iters).exp()
            )
        plan.to(torch.float64).numpy().astype("<f8").tofile(out)
    elif mode == "pot":
        import ot

        path, n, iters, reps, out = argv[2:7]
        n, iters, reps = int(n), int(iters), int(reps)
        cost = -np.fromfile(path, dtype="<f8").reshape(n, n)
        a = np.full(n, 1.0 / n)
        best, plan = best_of(
            reps,
            lambda: ot.sinkhorn(a, a, cost, 1.0, method="sinkhorn", numItermax=iters, stopThr=0.0),
        )
        np.asarray(plan, dtype="<f8").tofile(out)
    else:
        raise SystemExit(f"unknown mode {mode!r}")
    print(f"RESULT time_s={best}")


if __name__ == "__main__":
    main(sys.argv)
