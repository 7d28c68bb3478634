"""Session records: JSON Lines, one object per line, flushed as written so a crash loses nothing.

    {"type": "header", "session_id", "scenario": {...}, "policy", "seed", "started_utc"}
    {"type": "step", ...the agent.step fields...}           one per step
    {"type": "summary", ...the session summary...}          last, when the session ends
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

from shared.messages import AgentStep


class SessionRecorder:
    def __init__(self, path: str | Path, session_id: str, scenario: dict, policy: str, seed: int):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w", buffering=1)
        self._write({"type": "header", "session_id": session_id, "scenario": scenario, "policy": policy,
                     "seed": seed, "started_utc": dt.datetime.now(dt.timezone.utc).isoformat()})

    def _write(self, obj: dict) -> None:
        self._f.write(json.dumps(obj, separators=(",", ":")) + "\n")

    def step(self, s: AgentStep) -> None:
        self._write({"type": "step", **s.to_body()})

    def close(self, summary: dict) -> None:
        self._write({"type": "summary", **summary})
        self._f.close()


def read_session(path: str | Path) -> tuple[dict, list[dict], dict | None]:
    """(header, steps, summary) of a session file."""
    header, steps, summary = {}, [], None
    for line in Path(path).read_text().splitlines():
        obj = json.loads(line)
        kind = obj.pop("type")
        if kind == "header":
            header = obj
        elif kind == "step":
            steps.append(obj)
        elif kind == "summary":
            summary = obj
    return header, steps, summary
