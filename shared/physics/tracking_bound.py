"""How well a scan-and-aim tracker can follow a target with no ephemeris: the Kalman frontier.

A target whose motion is a random walk (the `random_walk` kind: an Ornstein-Uhlenbeck velocity of
sigma_v and tau, so an acceleration of power spectral density q = 2 sigma_v^2 / tau) is known only
through the scans.  Model a step as the session runs it: every `scan_every` steps a scan of three
points at radius r, which locates the beam centre to a per-axis variance

    (sd_ln^2 + 2 / (N SNR(r))) / (4 k^2 1.5 r^2)  +  jitter^2 / 1.5          (k = 4 ln2 / BW^2)

(the beam fit's covariance, with the receiver estimator's variance at the scan points' SNR
for N samples a dwell when a peak SNR is given, and the controller's jitter on the scan points),
then the aim, a lead after the scans' middle.  For this linear-Gaussian model the Kalman filter is the best
estimator there is, so its steady-state error at the aim, with the jitter on the aim itself, is
the best MAE a tracker of that structure reaches at that radius; the radius sets what the scans
cost in signal, so the pairs (efficiency, MAE) over r are the frontier of what such trackers can
trade.  It is an approximation, not a proof: the sim's measuring factor and jitter are uniform,
not Gaussian (an estimator built on their bounded support could beat it), and the trackers'
fits use a fourth dwell.  Measured trackers land within a few percent of it: on random-walk,
conscan at r = 0.49 scored 0.0335-0.0369 (seeds 1-3) against 0.0345, fit at r = 1 0.0234
against 0.0241.

`python -m shared.physics.tracking_bound` prints it for the public random-walk scenario under the paper's
timing (14 s steps, the aim 7 s after the scans' middle), at its own peak SNR and at 12 dB.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.physics import beam
from shared.physics.noise import measuring_ln_sd
from shared.physics.snr import estimate_ln_variance

SCAN_POINTS = 3
RAYLEIGH_MEAN = math.sqrt(math.pi / 2)  # E|e| / sd for an isotropic 2-D Gaussian e


@dataclass(frozen=True)
class BoundPoint:
    radius_deg: float
    scan_every: int
    mae_deg: float      # the mean pointing error of the dwells on the estimate, at best
    efficiency: float   # the mean gain of a step's dwells at that error


def _cv_transition(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    return F, Q


def scan_variance(radius_deg: float, snr_acc: float = 0.95, jitter_deg: float = 0.01,
                  beamwidth_deg: float = 2.0, peak_snr_linear: float | None = None,
                  samples_per_dwell: int = 2048) -> float:
    """Per-axis variance of one three-point scan's centre at radius r.  With peak_snr_linear, the
    receiver's estimator adds its 2 / (N SNR) to each scan dwell's log variance, at the SNR the
    scan points have (under 1 % of the measuring factor's at 30 dB, a third at 12 dB)."""
    k = beam.log_gain_curvature(beamwidth_deg)
    ln_var = measuring_ln_sd(snr_acc) ** 2
    if peak_snr_linear is not None:
        ln_var += float(estimate_ln_variance(peak_snr_linear * math.exp(-k * radius_deg**2), samples_per_dwell))
    return ln_var / (4 * k * k * 1.5 * radius_deg**2) + jitter_deg**2 / 3 / 1.5


def bound(radius_deg: float, *, accel_psd: float, step_s: float, lead_s: float, scan_every: int = 1,
          snr_acc: float = 0.95, jitter_deg: float = 0.01, beamwidth_deg: float = 2.0,
          peak_snr_linear: float | None = None, samples_per_dwell: int = 2048, cycles: int = 400) -> BoundPoint:
    """The steady-state frontier point at one radius: the filter run to convergence over `cycles` cycles of
    `scan_every` steps, the aim error averaged over the last cycle's steps."""
    if not (radius_deg > 0 and accel_psd > 0 and step_s > 0 and lead_s >= 0 and scan_every >= 1):
        raise ValueError("the bound needs a radius, accel_psd and step_s above 0, lead_s >= 0 and scan_every >= 1")
    R = scan_variance(radius_deg, snr_acc, jitter_deg, beamwidth_deg, peak_snr_linear, samples_per_dwell)
    F_step, Q_step = _cv_transition(step_s, accel_psd)
    F_aim, Q_aim = _cv_transition(lead_s, accel_psd)
    jitter_var = jitter_deg**2 / 3
    P = np.diag([1.0, 1e-2])
    aim_sd: list[float] = []
    for _ in range(cycles):
        aim_sd = []
        for i in range(scan_every):
            P = F_step @ P @ F_step.T + Q_step
            if i == 0:
                gain = P[:, 0] / (P[0, 0] + R)
                P = P - np.outer(gain, P[0])
            P_aim = F_aim @ P @ F_aim.T + Q_aim
            aim_sd.append(math.sqrt(P_aim[0, 0] + jitter_var))
    mae = RAYLEIGH_MEAN * float(np.mean(aim_sd))
    # A dwell at error e keeps exp(-k e^2); an isotropic Gaussian error of per-axis variance s^2
    # keeps 1 / (1 + 2 k s^2) on average.
    k = beam.log_gain_curvature(beamwidth_deg)
    kept = float(np.mean([1 / (1 + 2 * k * s * s) for s in aim_sd]))
    scan_gain = math.exp(-k * radius_deg**2)
    dwells = (SCAN_POINTS + 1) * scan_every
    efficiency = (SCAN_POINTS * scan_gain + (dwells - SCAN_POINTS) * kept) / dwells
    return BoundPoint(radius_deg, scan_every, mae, efficiency)


def frontier(radii_deg, scan_every=(1, 2, 3), **kwargs) -> list[BoundPoint]:
    """The bound at every radius and scan interval."""
    return [bound(float(r), scan_every=n, **kwargs) for n in scan_every for r in radii_deg]


def random_walk_accel_psd(sigma_v_deg_s: float, tau_s: float) -> float:
    """The acceleration PSD of an Ornstein-Uhlenbeck velocity: 2 sigma^2 / tau."""
    return 2 * sigma_v_deg_s**2 / tau_s


def scenario_frontier(scenario, radii_deg=np.arange(0.3, 1.05, 0.1), scan_every=(1,)) -> list[BoundPoint] | None:
    """The frontier for a scenario's random walk under the paper's timing (a step of four equal
    slots, a move and a dwell each: three scans, then the aim, two slots after the scans' middle),
    the additive noise profile and its own beam, noise and receiver (its peak SNR and samples a
    dwell); None for any other scenario."""
    target, sim, receiver = scenario.target, scenario.config.sim, scenario.config.receiver
    if (target.get("kind") != "random_walk" or sim.timing != "paper" or sim.noise_profile != "paper-additive"
            or sim.moves_per_step != SCAN_POINTS + 1 or sim.dwells_per_step != SCAN_POINTS + 1):
        return None
    step_s = sim.moving_period_s + sim.measuring_period_s
    return frontier(radii_deg, scan_every, accel_psd=random_walk_accel_psd(target["sigma_v_deg_s"], target["tau_s"]),
                    step_s=step_s, lead_s=step_s / 2, snr_acc=sim.snr_acc, jitter_deg=sim.pointing_error,
                    beamwidth_deg=sim.beamwidth_deg, peak_snr_linear=10 ** (receiver.peak_snr_db / 10),
                    samples_per_dwell=receiver.samples_per_dwell)


def main() -> None:
    from pathlib import Path

    from shared.scenario import load_scenario, replace_receiver

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "random-walk.toml")
    t = scenario.target
    print(f"random-walk (sigma_v {t['sigma_v_deg_s']} deg/s, tau {t['tau_s']:g} s), paper timing: "
          "14 s steps, the aim 7 s after the scans")
    for sc in (scenario, replace_receiver(scenario, peak_snr_db=12.0)):
        print(f"\npeak SNR {sc.config.receiver.peak_snr_db:g} dB")
        print(f"{'scan every':>10}  {'radius':>6}  {'best MAE':>9}  {'efficiency':>10}")
        for p in scenario_frontier(sc, scan_every=(1, 2, 3)):
            print(f"{p.scan_every:>10}  {p.radius_deg:6.2f}  {p.mae_deg:9.4f}  {p.efficiency:10.3f}")


if __name__ == "__main__":
    main()
