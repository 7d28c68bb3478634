"""Tracking policies by name: one factory each (FACTORIES), for the names shared/protocol/policies.py declares."""

from __future__ import annotations

from dataclasses import dataclass

from agent_svc.policies.base import Dwell, Policy, ScanPlan, StepInput
from agent_svc.policies.conscan import DOUBTLESS, ConscanPolicy
from agent_svc.policies.fit import FitPolicy, ln_noise_sd
from agent_svc.policies.program import ProgramPolicy
from agent_svc.policies.steptrack import StepTrackPolicy
from shared.paths import MODELS
from shared.protocol.policies import BY_NAME, LEARNED, NAMES


class UnknownPolicyError(ValueError):
    pass


@dataclass(frozen=True)
class PolicySetup:
    """What a policy is set up with for a dish and a scenario."""

    scan_radius_deg: float                 # the widest scan (acquisition)
    snr_acc: float = 0.95                  # the measuring factor's lower bound: the trackers' noise model
    model: str | None = None               # a learned policy's model (default: the shipped models/<name>)
    beamwidth_deg: float | None = None     # the dish's beam (a learned policy's codec is scaled to it)
    samples_per_dwell: int | None = None   # the receiver's: the trackers that count its estimator's noise
    doubt: bool = True                     # [agent] doubt: the trackers' doubt of a dwell (conscan.DOUBTLESS when off)


def _fit(setup: PolicySetup) -> Policy:
    return FitPolicy(scan_radius_deg=setup.scan_radius_deg, ln_noise_sd=ln_noise_sd(setup.snr_acc))


def _conscan(setup: PolicySetup) -> Policy:
    # The scenario's radius is its widest scan (acquisition); it narrows once it is sure.
    return ConscanPolicy(scan_radius_deg=setup.scan_radius_deg, ln_noise_sd=ln_noise_sd(setup.snr_acc),
                         samples_per_dwell=setup.samples_per_dwell,
                         **({"beamwidth_deg": setup.beamwidth_deg} if setup.beamwidth_deg else {}),
                         **({} if setup.doubt else DOUBTLESS))


def _learned(name: str):
    def make(setup: PolicySetup) -> Policy:
        # Imported here: torch and SB3 load only for the learned policies.
        from agent_svc.policies.rl import learned_policy

        return learned_policy(setup.model or MODELS / name, name, BY_NAME[name].learned_modes, setup)
    return make


FACTORIES = {
    "fit": _fit, "conscan": _conscan, "rl": _learned("rl"), "rl-paper": _learned("rl-paper"),
    "program": lambda setup: ProgramPolicy(scan_radius_deg=setup.scan_radius_deg),
    "steptrack": lambda setup: StepTrackPolicy(scan_radius_deg=setup.scan_radius_deg),
}
assert tuple(FACTORIES) == NAMES, "a policy without a factory, or a factory without a name in shared/protocol/policies.py"


def make_policy(name: str, scan_radius_deg: float, snr_acc: float = 0.95, model: str | None = None,
                beamwidth_deg: float | None = None, samples_per_dwell: int | None = None, doubt: bool = True) -> Policy:
    """A policy by name, set up as PolicySetup's fields say."""
    factory = FACTORIES.get(name)
    if factory is None:
        raise UnknownPolicyError(f"unknown policy {name!r}; known: {', '.join(NAMES)}")
    return factory(PolicySetup(scan_radius_deg, snr_acc, model, beamwidth_deg, samples_per_dwell, doubt))


def policy_for(name: str, scenario, model: str | None = None) -> Policy:
    """The named policy set up for a scenario (its scan radius, measuring accuracy, beam and receiver)."""
    return make_policy(name, scenario.agent.scan_radius_deg, scenario.config.sim.snr_acc, model,
                       beamwidth_deg=scenario.config.sim.beamwidth_deg,
                       samples_per_dwell=scenario.config.receiver.samples_per_dwell, doubt=scenario.agent.doubt)


__all__ = ["Dwell", "Policy", "PolicySetup", "ScanPlan", "StepInput", "FACTORIES", "LEARNED", "NAMES", "make_policy",
           "policy_for", "UnknownPolicyError"]
