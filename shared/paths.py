"""Where the project's data files live (the repository layout; installs are editable)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
DEFAULT_SCENARIO = SCENARIOS / "paper-m33.toml"
SESSIONS = ROOT / "sessions"
VIEWER_TARGETS = ROOT / "targets" / "satellites.toml"  # the viewer's extra targets (TLEs and others)
