"""Where the project's data files live (the repository layout; installs are editable).

Declared once: every service and tool takes these paths from here."""

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
DEFAULT_SCENARIO = SCENARIOS / "paper-m33.toml"
MODELS = ROOT / "models"             # the shipped models (tracked; the registry reads them, never writes there)
RUNS = ROOT / "runs"                 # training and tuning runs (configs, checkpoints, TensorBoard)
VIEWER_TARGETS = ROOT / "targets" / "satellites.toml"  # the viewer's extra targets (TLEs and others)


# What a run writes, each movable by an environment variable (the tests point all of them
# under pytest's tmp_path, for every process they start).
def sessions_dir() -> Path:
    """The agent's session records: $BEAMLOCK_SESSIONS, else sessions/ (agent_svc --sessions wins)."""
    return Path(os.environ.get("BEAMLOCK_SESSIONS") or ROOT / "sessions")


def models_dir() -> Path:
    """The models the registry registers (training jobs, tune --train-best): $BEAMLOCK_MODELS, else
    .beamlock/models/ (ignored by git: the shipped models/ stays as shipped)."""
    return Path(os.environ.get("BEAMLOCK_MODELS") or ROOT / ".beamlock" / "models")


def runs_dir() -> Path:
    """Training and tuning runs: $BEAMLOCK_RUNS, else runs/."""
    return Path(os.environ.get("BEAMLOCK_RUNS") or RUNS)


def logs_dir() -> Path:
    """Logs of the services `beamlock up` and `track` start: $BEAMLOCK_LOGS, else .beamlock/logs/."""
    return Path(os.environ.get("BEAMLOCK_LOGS") or ROOT / ".beamlock" / "logs")
