"""The tracking policies' names: what an `agent.start` may ask for, what the viewer lists and
what bench runs.  The policies themselves live in agent_svc/policies/."""

CLASSICAL = ("fit", "conscan", "program", "steptrack")
LEARNED = ("rl", "rl-paper")  # trained models, shipped under models/<name>/
NAMES = (*CLASSICAL, *LEARNED)  # every name agent_svc.policies.make_policy takes
TRAINABLE = ("rl", "rl-fit", "rl-paper")  # trainer_svc/hyperparams.yaml's entries: what train, tune and a job take
