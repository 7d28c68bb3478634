"""The tracking policies by name: what an `agent.start` may ask for, what the viewer lists, what
bench runs and plots.  Each name has one factory in agent_svc/policies (FACTORIES), which checks
at import that it has one for every name here, and none more."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PolicyInfo:
    name: str
    # A trained model (models/<name>/): the env modes its models may be trained in, the first what a
    # card that names none was (none: a classical tracker).
    learned_modes: tuple[str, ...] = ()
    closed_loop: bool = True         # it steers on the signal (`program` follows the ephemeris alone)


POLICIES = (
    PolicyInfo("fit"), PolicyInfo("conscan"),
    PolicyInfo("rl", learned_modes=("assisted", "scheduled")), PolicyInfo("rl-paper", learned_modes=("paper",)),
    PolicyInfo("program", closed_loop=False), PolicyInfo("steptrack"),
)
BY_NAME = {p.name: p for p in POLICIES}
NAMES = tuple(BY_NAME)  # every name agent_svc.policies.make_policy takes, in the order bench shows them
LEARNED = tuple(p.name for p in POLICIES if p.learned_modes)
CLASSICAL = tuple(p.name for p in POLICIES if not p.learned_modes)
CLOSED_LOOP = tuple(p.name for p in POLICIES if p.closed_loop)
OPEN_LOOP = tuple(p.name for p in POLICIES if not p.closed_loop)
TRAINABLE = ("rl", "rl-fit", "rl-paper")  # trainer_svc/hyperparams.yaml's entries: what train, tune and a job take
