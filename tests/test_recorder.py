"""Session records: each record whole on disk before the next, and a record cut by a crash is
left out on reading rather than breaking the file."""

from __future__ import annotations

import os

from agent_svc.recorder import SessionRecorder, read_session
from shared.protocol.messages import AgentStep


def step(n: int) -> AgentStep:
    return AgentStep(session_id="s", step=n, phase="TRACK", t=float(n), scan_x_deg=[0.0] * 3, scan_y_deg=[0.0] * 3,
                     scan_snr_db=[30.0] * 3, scan_radius_deg=1.0, aim_cmd_x_deg=0.0, aim_cmd_y_deg=0.0,
                     aim_x_deg=0.0, aim_y_deg=0.0, aim_snr_db=30.0, est_x_deg=0.0, est_y_deg=0.0)


def test_every_step_is_on_disk_as_soon_as_it_is_recorded(tmp_path):
    path = tmp_path / "s.jsonl"
    rec = SessionRecorder(path, "s", {"scenario": {}}, "fit", 1)
    for n in range(5):
        rec.step(step(n))
        # Read by another reader while the recorder is open (as after a crash): nothing is buffered.
        _, steps, summary = read_session(path)
        assert [s["step"] for s in steps] == list(range(n + 1)) and summary is None
    rec.close({"mae_deg": 0.01})
    header, steps, summary = read_session(path)
    assert header["policy"] == "fit" and len(steps) == 5 and summary == {"mae_deg": 0.01}


def test_a_record_cut_by_a_crash_is_left_out(tmp_path):
    path = tmp_path / "s.jsonl"
    rec = SessionRecorder(path, "s", {}, "fit", 1)
    rec.step(step(0))
    with open(path, "ab") as f:  # the crash: half a record, no newline
        f.write(b'{"type":"step","step":1,"pha')
    _, steps, summary = read_session(path)
    assert [s["step"] for s in steps] == [0] and summary is None
    os.close(rec._fd)
