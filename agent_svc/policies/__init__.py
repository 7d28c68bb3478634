"""Tracking policies by name."""

from __future__ import annotations

from agent_svc.policies.base import Dwell, Policy, ScanPlan, StepInput
from agent_svc.policies.fit import FitPolicy
from agent_svc.policies.program import ProgramPolicy
from agent_svc.policies.steptrack import StepTrackPolicy

POLICIES = {"fit": FitPolicy, "program": ProgramPolicy, "steptrack": StepTrackPolicy}


class UnknownPolicyError(ValueError):
    pass


def make_policy(name: str, scan_radius_deg: float) -> Policy:
    cls = POLICIES.get(name)
    if cls is None:
        raise UnknownPolicyError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
    return cls(scan_radius_deg=scan_radius_deg)


__all__ = ["Dwell", "Policy", "ScanPlan", "StepInput", "POLICIES", "make_policy", "UnknownPolicyError"]
