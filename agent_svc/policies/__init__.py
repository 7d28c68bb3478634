"""Tracking policies by name."""

from __future__ import annotations

from agent_svc.policies.base import Dwell, Policy, ScanPlan, StepInput
from agent_svc.policies.conscan import ConscanPolicy
from agent_svc.policies.fit import FitPolicy, ln_noise_sd
from agent_svc.policies.program import ProgramPolicy
from agent_svc.policies.steptrack import StepTrackPolicy
from shared.paths import MODELS
from shared.policies import LEARNED, NAMES

POLICIES = {"fit": FitPolicy, "conscan": ConscanPolicy, "program": ProgramPolicy, "steptrack": StepTrackPolicy}  # shared.policies.CLASSICAL


class UnknownPolicyError(ValueError):
    pass


def make_policy(name: str, scan_radius_deg: float, snr_acc: float = 0.95, model: str | None = None,
                beamwidth_deg: float | None = None, samples_per_dwell: int | None = None) -> Policy:
    """A policy by name.  samples_per_dwell: the receiver's, for the trackers that count its
    estimator's noise (conscan and the scheduled rl's; None: the measuring factor alone)."""
    if name in LEARNED:
        from agent_svc.policies.rl import AssistedRLPolicy, RLPolicy, ScheduledRLPolicy, model_mode

        # Each model runs at the scale it was trained at: its card's env rebuilds its codec, scaled to
        # the beam it will see (beamwidth_deg) from the one it was trained on.  An `rl` model is either
        # the scheduler of the conscan tracker (the shipped one) or the fit tracker's corrector
        # (models/rl-fit): its card says which.
        if name == "rl":
            path = model or MODELS / name
            if model_mode(path) == "scheduled":
                return ScheduledRLPolicy(path, scan_radius_deg=scan_radius_deg, snr_acc=snr_acc,
                                         beamwidth_deg=beamwidth_deg, samples_per_dwell=samples_per_dwell)
            return AssistedRLPolicy(path, snr_acc=snr_acc, beamwidth_deg=beamwidth_deg)
        return RLPolicy(model or MODELS / name, name=name, beamwidth_deg=beamwidth_deg)
    cls = POLICIES.get(name)
    if cls is None:
        raise UnknownPolicyError(f"unknown policy {name!r}; known: {', '.join(NAMES)}")
    if cls is FitPolicy:
        return FitPolicy(scan_radius_deg=scan_radius_deg, ln_noise_sd=ln_noise_sd(snr_acc))
    if cls is ConscanPolicy:
        # The scenario's radius is its widest scan (acquisition); it narrows once it is sure.
        return ConscanPolicy(scan_radius_deg=scan_radius_deg, ln_noise_sd=ln_noise_sd(snr_acc),
                             samples_per_dwell=samples_per_dwell,
                             **({"beamwidth_deg": beamwidth_deg} if beamwidth_deg else {}))
    return cls(scan_radius_deg=scan_radius_deg)


def policy_for(name: str, scenario, model: str | None = None) -> Policy:
    """The named policy set up for a scenario (its scan radius, measuring accuracy, beam and receiver)."""
    return make_policy(name, scenario.agent.scan_radius_deg, scenario.config.sim.snr_acc, model,
                       beamwidth_deg=scenario.config.sim.beamwidth_deg,
                       samples_per_dwell=scenario.config.receiver.samples_per_dwell)


__all__ = ["Dwell", "Policy", "ScanPlan", "StepInput", "POLICIES", "LEARNED", "NAMES", "make_policy", "policy_for", "UnknownPolicyError"]
