"""Speed of the policy core: feedback evaluations per second and design time.

Run:  python benchmarks/policies_bench.py [--order N]   (N = 2 or 3, default both; 4 as well
      with --order 4)
Aims, order 2: >= 2e7 feedback evaluations per second on one core over 10^6 states;
design time per axis model < 50 ms. Order 3: >= 1e5 plan evaluations per second on one
core; design time per axis model < 2 s, also with the margins of a sampled
implementation.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from policies import _kernels_n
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


def quadrotor(tau: float, k: float = 0.4) -> dict:
    """An axis with drag k (1/s) and a first-order actuator lag tau (s): position, velocity,
    actuator acceleration."""
    return dict(A=[[0.0, 1.0, 0.0], [0.0, -k, 1.0], [0.0, 0.0, -1.0 / tau]], B=[0.0, 0.0, 1.0 / tau],
                umax=5.0, dmax=1.0, scales=[1.0, 1.5, 20.0])


MODELS_N = {
    "quadrotor tau=0.08": quadrotor(0.08),
    "quadrotor tau=0.05": quadrotor(0.05),
    "mixed diag(-2,0.5,1.5)": dict(A=np.diag([-2.0, 0.5, 1.5]), B=[1.0, 1.0, 1.0], umax=2.0, dmax=0.5,
                                   alpha=0.05),
}
MODELS_4 = {
    "quadrotor + lag 0.02": dict(A=[[0.0, 1.0, 0.0, 0.0], [0.0, -0.4, 1.0, 0.0], [0.0, 0.0, -12.5, 12.5],
                                    [0.0, 0.0, 0.0, -50.0]], B=[0.0, 0.0, 0.0, 50.0], umax=5.0, dmax=1.0,
                                 scales=[1.0, 1.5, 20.0, 40.0]),
}


def plans_one_core(fb: MinMaxFeedback, x: np.ndarray, start=None) -> None:
    """Plans of states ``x`` (k, n) by the one-thread build of the order-n kernel."""
    table = fb._table
    k, n = x.shape
    if start is None:
        warm, s0, t0 = np.zeros(k, dtype=np.bool_), np.zeros(k), np.zeros((k, n))
    else:
        warm, s0 = np.ones(k, dtype=np.bool_), start.sign
        t0 = np.concatenate([start.switches, start.t_go[:, None]], axis=1)
    out = (np.empty(k), np.empty((k, n)), np.empty(k, dtype=np.int64))
    _kernels_n._plan_n_serial(x, np.zeros(k, dtype=np.int64), table._Zn, table._lam, table.orders, warm, s0, t0,
                              *out)


def worst_case_step(fb: MinMaxFeedback, x: np.ndarray, plan, dt: float) -> np.ndarray:
    """States dt after ``x`` under their plans with v = +-v_max (the worst-case disturbance), exactly
    in eigen-coordinates."""
    m = fb.model
    zeta = fb.zeta(x)
    lam = m.lam
    edges = np.concatenate([np.zeros((x.shape[0], 1)), np.minimum(plan.switches, dt), np.full((x.shape[0], 1), dt)],
                           axis=1)
    for j in range(edges.shape[1] - 1):
        h = (edges[:, j + 1] - edges[:, j])[:, None]
        w = (plan.sign * (-1.0) ** j)[:, None]
        e = np.expm1(lam * h)
        zeta = zeta + e * zeta + w * np.where(lam == 0, h, e / np.where(lam == 0, 1.0, lam))
    return zeta @ (m.P * m.v_max).T


def bench_order_n(models: dict) -> None:
    rng = np.random.default_rng(0)
    print(f"{'model (order n)':<24} {'cold plans/s':>13} {'warm plans/s':>13} {'threads plans/s':>16} "
          f"{'design ms':>10} {'sampled design ms':>18}")
    for name, kw in models.items():
        model = AxisModel.build(**kw)
        fb = MinMaxFeedback(model)
        d = design(model)
        x = rng.uniform(-1, 1, (20000, model.n)) * model.region.support(np.eye(model.n))  # spread over W
        x = np.ascontiguousarray(x)
        plans_one_core(fb, x[:100])
        t_cold = best_of(lambda: plans_one_core(fb, x), repeat=3)
        p = fb.plan(x)
        ok = np.isfinite(p.t_go)
        x, p = x[ok], type(p)(p.sign[ok], p.t_switch[ok], p.t_go[ok], p.switches[ok])
        dt = 0.01 * d.t_max  # a sample period of 1 % of t_max
        x1 = np.ascontiguousarray(worst_case_step(fb, x, p, dt))
        start = p.advance(dt)
        plans_one_core(fb, x1[:100], type(p)(*(a[:100] for a in (start.sign, start.t_switch, start.t_go,
                                                                  start.switches))))
        t_warm = best_of(lambda: plans_one_core(fb, x1, start), repeat=3)
        fb.plan(x[:1000])
        t_thr = best_of(lambda: fb.plan(x), repeat=3)
        t_design = best_of(lambda: design(model), repeat=3)
        t_sampled = best_of(lambda: design(model, Sampling(period=0.01 * d.t_max)), repeat=3)
        print(f"{name + f' ({model.n})':<24} {x.shape[0] / t_cold:>13.3g} {x1.shape[0] / t_warm:>13.3g} "
              f"{x.shape[0] / t_thr:>16.3g} {1e3 * t_design:>10.1f} {1e3 * t_sampled:>18.1f}")


def bench_order_2() -> None:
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--order", type=int, choices=(2, 3, 4), action="append",
                        help="axis orders to measure (default 2 and 3)")
    orders = parser.parse_args().order or [2, 3]
    if 2 in orders:
        bench_order_2()
    if 3 in orders:
        bench_order_n(MODELS_N)
    if 4 in orders:
        bench_order_n(MODELS_4)


if __name__ == "__main__":
    main()
