"""Speed of the policy core: feedback evaluations per second and design time.

Run:  python benchmarks/policies_bench.py
Aims: >= 2e7 feedback evaluations per second on one core over 10^6 states;
design time per axis model < 50 ms.
"""

from __future__ import annotations

import time

import numpy as np

from policies.model import AxisModel
from policies.sets import Sampling, design
from policies.time_optimal import MinMaxFeedback

MODELS = {
    "paper diag(1,10)": dict(A=[[1.0, 0.0], [0.0, 10.0]], B=[1.0, 1.0], umax=1.0, dmax=0.2, alpha=0.1),
    "drag k=0.4": dict(A=[[0.0, 1.0], [0.0, -0.4]], B=[0.0, 1.0], umax=3.0, dmax=1.0, scales=[1.0, 1.5]),
    "unstable/stable": dict(A=[[0.5, 1.0], [0.0, -2.0]], B=[0.0, 1.0], umax=2.0, dmax=0.5, alpha=0.5),
}


def best_of(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    rng = np.random.default_rng(0)
    print(f"{'model':<18} {'f_u* evals/s':>13} {'plan evals/s':>13} {'design ms':>10} {'sampled design ms':>18}")
    for name, kw in MODELS.items():
        model = AxisModel.build(**kw)
        fb = MinMaxFeedback(model)
        d = design(model)
        # states spread over S* and a little beyond
        span = np.abs(np.stack([np.linspace(-1, 1, 5)] * 2, -1)).max() * 1.2
        x = rng.uniform(-1, 1, (10**6, 2)) * span * np.max(model.region.support(np.eye(2)))
        fb.f_u(x[:1000])
        t_fb = best_of(lambda: fb.f_u(x))
        xs = x[:10**5]
        t_plan = best_of(lambda: fb.plan(xs), repeat=3)
        t_design = best_of(lambda: design(model))
        t_sampled = best_of(lambda: design(model, Sampling(period=0.01 * d.t_max)), repeat=3)
        print(f"{name:<18} {x.shape[0] / t_fb:>13.3g} {xs.shape[0] / t_plan:>13.3g} "
              f"{1e3 * t_design:>10.1f} {1e3 * t_sampled:>18.1f}")


if __name__ == "__main__":
    main()
