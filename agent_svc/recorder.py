"""Session records: JSON Lines, one object per line, each written whole and synced to disk before
the next step, so a crash (of the agent, or of the machine) loses no step that was recorded.

    {"type": "header", "session_id", "scenario": {...}, "policy", "seed", "started_utc"}
    {"type": "step", ...the agent.step fields...}           one per step
    {"type": "summary", ...the session summary...}          last, when the session ends
"""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path

from shared.protocol.messages import AgentStep


class SessionRecorder:
    def __init__(self, path: str | Path, session_id: str, scenario: dict, policy: str, seed: int):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # One write per record on an append-only descriptor: a record is on disk whole or not at all.
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        self._write({"type": "header", "session_id": session_id, "scenario": scenario, "policy": policy,
                     "seed": seed, "started_utc": dt.datetime.now(dt.timezone.utc).isoformat()})

    def _write(self, obj: dict) -> None:
        line = (json.dumps(obj, separators=(",", ":")) + "\n").encode()
        while line:  # os.write may write less than asked (a full disk, a signal)
            line = line[os.write(self._fd, line):]
        os.fsync(self._fd)

    def step(self, s: AgentStep) -> None:
        self._write({"type": "step", **s.to_body()})

    def close(self, summary: dict) -> None:
        self._write({"type": "summary", **summary})
        os.close(self._fd)


def read_session(path: str | Path) -> tuple[dict, list[dict], dict | None]:
    """(header, steps, summary) of a session file."""
    header, steps, summary = {}, [], None
    text = Path(path).read_text()
    lines = text.split("\n")
    # A record is whole once its newline is written: a last line without one is a write a crash cut.
    for line in lines[:-1]:
        obj = json.loads(line)
        kind = obj.pop("type")
        if kind == "header":
            header = obj
        elif kind == "step":
            steps.append(obj)
        elif kind == "summary":
            summary = obj
    return header, steps, summary
