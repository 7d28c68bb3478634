"""Speed figures of the learned side, each against its target (DESIGN section 6), side by side:
policy decision latency on one CPU thread, and training-environment steps per second."""

from __future__ import annotations

import statistics
import time

import numpy as np

DECISION_TARGET_MS = 2.0
ENV_TARGET_STEPS_S = 20_000


def _median_ms(fn, n: int) -> float:
    samples = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def decision_latency(policies=("fit", "conscan", "rl", "rl-paper"), n: int = 300) -> list[dict]:
    """Median time of one decision (observation build + network forward + action), one thread."""
    import torch

    from agent_svc.policies import make_policy
    from agent_svc.policies.base import Dwell, StepInput
    from agent_svc.policies.rl import ModelError

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    rows = []
    for name in policies:
        try:
            pol = make_policy(name, 1.0)
        except ModelError as exc:
            rows.append({"what": f"decision {name}", "error": str(exc)})
            continue
        pol.reset(30.0, 40.0, 0.0)
        t = [0.0]

        def one():
            t[0] += 14.0
            plan = pol.scan_plan(t[0])
            scans = [Dwell(plan.x_deg + rng.normal(0, 0.5), plan.y_deg + rng.normal(0, 0.5), 500.0 + rng.normal(0, 5),
                           27.0, t[0] + k) for k in range(3)]
            pol.aim(StepInput(scans, Dwell(plan.x_deg, plan.y_deg, 900.0, 29.5, t[0] - 3), t[0] + 6, None, 2.0))

        for _ in range(20):
            one()
        ms = _median_ms(one, n)
        rows.append({"what": f"decision {name}", "median_ms": ms, "target_ms": DECISION_TARGET_MS,
                     "ratio_to_target": ms / DECISION_TARGET_MS})
    return rows


def env_throughput(n_envs=(1, 64), steps: int = 200, mode: str = "paper") -> list[dict]:
    from trainer_svc.env import EnvConfig
    from trainer_svc.gym_env import action_space, make_batch

    rows = []
    for n in n_envs:
        cfg = EnvConfig(mode=mode)
        b = make_batch(n, cfg, seed=0)
        b.reset()
        a = np.zeros((n, action_space(b).shape[0]))
        t0 = time.perf_counter()
        for _ in range(steps):
            b.step(a)
        rate = n * steps / (time.perf_counter() - t0)
        rows.append({"what": f"env steps/s ({mode}, {n} env{'s' if n > 1 else ''})", "steps_per_s": rate,
                     "target_steps_per_s": ENV_TARGET_STEPS_S, "ratio_to_target": rate / ENV_TARGET_STEPS_S})
    return rows


def all_env_throughput() -> list[dict]:
    """Decision latency and the env's steps/s in each mode (the scheduled one is the shipped `rl`'s)."""
    return (decision_latency() + env_throughput() + env_throughput((8, 64), mode="assisted")
            + env_throughput((8, 64), mode="scheduled"))


def main(quiet: bool = False) -> list[dict]:
    rows = all_env_throughput()
    for r in [] if quiet else rows:
        if "error" in r:
            print(f"{r['what']:<40} {r['error']}")
        elif "median_ms" in r:
            print(f"{r['what']:<40} {r['median_ms']:8.3f} ms median   target {r['target_ms']} ms   "
                  f"ratio {r['ratio_to_target']:.2f} (lower is better)")
        else:
            print(f"{r['what']:<40} {r['steps_per_s']:10.0f}   target {r['target_steps_per_s']}   "
                  f"ratio {r['ratio_to_target']:.2f} (higher is better)")
    return rows
