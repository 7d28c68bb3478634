"""Speed figures of the learned side, each against its target (DESIGN section 6), side by side:
policy decision latency on one CPU thread, and training-environment steps per second."""

from __future__ import annotations

import statistics
import time

import numpy as np

DECISION_TARGET_MS = 2.0
FLAG_TARGET_MS = 1.0  # RFI flagging of one 2,048-sample dwell (issue 27)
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


def message_codec(n: int = 20_000) -> list[dict]:
    """Mean microseconds to encode, and to decode with every check of the schema, the messages a
    tracking step sends most (a mount command and its reply, the mount's state, the agent's step)."""
    from shared.protocol.messages import AgentStep, Command, MountState, Reply
    from shared.protocol.schema import decode, encode

    three = [1.0, 2.0, 3.0]
    messages = (Command(commander="agent/x", cmd_id=5), Reply(accepted=True, cmd_id=5),
                MountState(state="TRACKING", reason="goto arrived", commanded_x_deg=1.0, commanded_y_deg=2.0,
                           measured_x_deg=1.0, measured_y_deg=2.0, measured_az_deg=3.0, measured_el_deg=40.0,
                           arrived=True, cmd_id=3, commander="agent/x", hw_t=1.0),
                AgentStep(session_id="s", step=1, phase="TRACK", t=1.0, scan_x_deg=three, scan_y_deg=three,
                          scan_snr_db=three, scan_radius_deg=1.0, aim_cmd_x_deg=1.0, aim_cmd_y_deg=1.0, aim_x_deg=1.0,
                          aim_y_deg=1.0, aim_snr_db=1.0, est_x_deg=1.0, est_y_deg=1.0))
    rows = []
    for msg in messages:
        payload = encode(msg, src="agent/x", seq=1, t=1.0)
        times = {}
        for what, fn in (("encode_us", lambda: encode(msg, src="agent/x", seq=1, t=1.0)),
                         ("decode_us", lambda: decode(payload))):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            times[what] = (time.perf_counter() - t0) / n * 1e6
        rows.append({"what": f"encode / decode {msg.TYPE}", **times, "bytes": len(payload)})
    return rows


def dwell_estimation(n: int = 400, samples: int = 2048) -> list[dict]:
    """Median milliseconds to estimate one dwell's SNR from its IQ, without and with the RFI flagger
    (sdr_svc/flagging.py), side by side, on a clean dwell, one with radar pulses and one with a
    carrier 5.3 bins from the beacon (fitted out with it)."""
    from sdr_svc.estimator import SnrEstimator
    from sdr_svc.flagging import flag_dwell
    from shared.config import SimRfiConfig
    from shared.physics.interference import Impairments

    rng = np.random.default_rng(0)
    k = 256
    beacon = np.sqrt(1000.0) * np.exp(2j * np.pi * k * np.arange(samples) / samples)
    noise = (rng.standard_normal(samples) + 1j * rng.standard_normal(samples)) * np.sqrt(0.5)
    clean = (beacon + noise).astype(np.complex64)
    pulsed, _ = Impairments(SimRfiConfig(pulse_width_us=20.0, pulse_inr_db=40.0), 1e6, 0.0).apply(beacon, noise, k, 0, 1)
    carrier, _ = Impairments(SimRfiConfig(carrier_duty=1.0, carrier_offset_hz=5.3e6 / samples, carrier_inr_db=20.0),
                             1e6, 0.0).apply(beacon, noise, k, 0, 1)
    rows = []
    for what, iq in (("clean", clean), ("radar pulses", pulsed), ("a carrier beside the beacon", carrier)):
        off, on = SnrEstimator(k, flagging=False), SnrEstimator(k, flagging=True)
        base = _median_ms(lambda: off(iq), n)
        flagged = _median_ms(lambda: on(iq), n)
        alone = _median_ms(lambda: flag_dwell(iq, k), n)
        rows.append({"what": f"flag a {samples}-sample dwell ({what})", "median_ms": alone, "target_ms": FLAG_TARGET_MS,
                     "ratio_to_target": alone / FLAG_TARGET_MS, "estimate_ms": base, "estimate_flagged_ms": flagged})
    return rows


def all_env_throughput() -> list[dict]:
    """Decision latency, the env's steps/s in each mode (the scheduled one is the shipped `rl`'s) and
    the message codec's speed."""
    return (decision_latency() + env_throughput() + env_throughput((8, 64), mode="assisted")
            + env_throughput((8, 64), mode="scheduled") + message_codec() + dwell_estimation())


def main(quiet: bool = False) -> list[dict]:
    rows = all_env_throughput()
    for r in [] if quiet else rows:
        if "error" in r:
            print(f"{r['what']:<40} {r['error']}")
        elif "decode_us" in r:
            print(f"{r['what']:<40} {r['encode_us']:8.2f} / {r['decode_us']:.2f} us   ({r['bytes']} bytes)")
        elif "estimate_ms" in r:
            print(f"{r['what']:<40} {r['median_ms']:8.3f} ms median   target {r['target_ms']} ms   "
                  f"ratio {r['ratio_to_target']:.2f}; the SNR estimate {r['estimate_ms']:.3f} ms, with flagging "
                  f"{r['estimate_flagged_ms']:.3f} ms")
        elif "median_ms" in r:
            print(f"{r['what']:<40} {r['median_ms']:8.3f} ms median   target {r['target_ms']} ms   "
                  f"ratio {r['ratio_to_target']:.2f} (lower is better)")
        else:
            print(f"{r['what']:<40} {r['steps_per_s']:10.0f}   target {r['target_steps_per_s']}   "
                  f"ratio {r['ratio_to_target']:.2f} (higher is better)")
    return rows
