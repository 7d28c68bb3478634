"""SigMF recording and playback: what the recorder writes validates with the `sigmf` library after
every dwell (a killed session leaves a valid file), a recorded session on the in-memory stack
played back through an SDR service with source "sigmf" gives the same SNR sequence, bad
directories are refused before a session starts, and bad recordings are one clear line each."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest
from sigmf import SigMFFile, sigmffile

from beamlock.client import run_track
from conftest import SITE, Collector, MemoryStack, scenario_file
from sdr_svc.recording import RecordingError, SigmfRecording, recording_paths
from sdr_svc.sources import SourceError
from sdr_svc.sources.base import IqCapture
from sdr_svc.sources.sigmf_file import SigmfSource
from shared.config import ReceiverConfig
from shared.protocol.keys import Keys
from shared.protocol.messages import AgentStart, Command, DwellRequest, Reply, ServiceState, SnrMeasurement
from shared.scenario import load_scenario

KEYS = Keys(SITE)
WINDOW = {"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:12:00+07:00"}


def capture(t: float, seed: int, n: int = 2048, rate: float = 1e6) -> IqCapture:
    rng = np.random.default_rng(seed)
    iq = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    return IqCapture(t, t + 1.0, rate, 256, iq)


def validated(meta_path):
    f = sigmffile.fromfile(str(meta_path))
    f.validate()  # raises on an invalid recording
    return f


def test_every_dwell_leaves_a_valid_recording_with_its_annotation(tmp_path):
    rec = SigmfRecording(str(tmp_path / "iq" / "new"), "s1", 1e6, 851e6, "beamlock simulator")
    # No dwell yet: the data file is empty (which sigmf cannot map), the metadata valid.
    empty = SigMFFile(metadata=json.loads(rec.meta_path.read_text()))
    empty.validate()
    assert empty.get_annotations() == [] and rec.data_path.stat().st_size == 0
    caps = [capture(1.756e9 + 10 * i, i) for i in range(3)]
    for i, cap in enumerate(caps):
        rec.add(cap, ("scan", "scan", "aim")[i], {"dwell_id": i + 1, "snr_db": 20.0 + i, "commanded_x_deg": 1.5,
                                                   "measured_x_deg": 1.4999, "commanded_y_deg": None})
        # Not closed: what a killed session leaves.  Valid, with every dwell so far.
        f = validated(rec.meta_path)
        assert len(f.get_annotations()) == i + 1 and f.sample_count == 2048 * (i + 1)
    rec.close()
    f = validated(rec.meta_path)
    g = f.get_global_info()
    assert g["core:datatype"] == "cf32_le" and g["core:sample_rate"] == 1e6
    caps_meta = f.get_captures()
    assert [c["core:sample_start"] for c in caps_meta] == [0, 2048, 4096]
    assert caps_meta[0]["core:frequency"] == 851e6 and caps_meta[1]["core:datetime"] == "2025-08-24T01:46:50.000000Z"
    ann = f.get_annotations()
    assert [a["core:label"] for a in ann] == ["scan", "scan", "aim"]
    assert ann[2]["core:sample_start"] == 4096 and ann[2]["core:sample_count"] == 2048
    assert ann[1]["beamlock:dwell_id"] == 2 and ann[1]["beamlock:snr_db"] == 21.0
    assert ann[0]["beamlock:commanded_x_deg"] == 1.5 and "beamlock:commanded_y_deg" not in ann[0]  # None: left out
    np.testing.assert_array_equal(f.read_samples(2048, 2048), caps[1].iq)  # bit-exact


def test_a_dwell_writes_its_own_entries_and_the_metadata_is_written_whole_only_as_it_doubles(tmp_path):
    rec = SigmfRecording(str(tmp_path), "s1", 1e6, 851e6, "x")
    cap = capture(1.756e9, 0, n=64)
    inode = rec.meta_path.stat().st_ino
    replaced = 0
    for i in range(400):
        rec.add(cap, "aim", {"dwell_id": i + 1, "snr_db": 20.0, "label": "x" * (i % 7)})
        meta = json.loads(rec.meta_path.read_text())  # valid JSON after every dwell, not closed
        assert len(meta["captures"]) == len(meta["annotations"]) == i + 1
        assert meta["annotations"][-1]["beamlock:dwell_id"] == i + 1
        replaced += rec.meta_path.stat().st_ino != inode
        inode = rec.meta_path.stat().st_ino
    # Written whole when the room ran out, each time with as much room again: a handful of times
    # in 400 dwells (each dwell once, as it was, would be 400).
    assert 3 <= replaced == rec.meta_rewrites - 1 <= 8
    padded = rec.meta_path.stat().st_size
    validated(rec.meta_path)
    rec.close()
    f = validated(rec.meta_path)
    assert len(f.get_annotations()) == 400 and f.sample_count == 64 * 400
    assert rec.meta_path.stat().st_size < padded and "  " not in rec.meta_path.read_text()  # compact once closed


def test_a_bad_directory_or_an_existing_recording_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(RecordingError, match="is not a directory"):
        recording_paths(str(tmp_path / "file" / "sub"), "s1")
    with pytest.raises(RecordingError, match="must be a file name"):
        recording_paths(str(tmp_path), "../s1")
    (tmp_path / "s1.sigmf-data").write_bytes(b"")
    with pytest.raises(RecordingError, match="already exists"):
        recording_paths(str(tmp_path), "s1")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(RecordingError, match="not writable"):
            recording_paths(str(ro), "s1")


def test_a_dwell_at_another_sample_rate_ends_the_recording_with_an_error(tmp_path):
    rec = SigmfRecording(str(tmp_path), "s1", 1e6, 851e6, "x")
    with pytest.raises(RecordingError, match="2e\\+06 S/s in a recording at 1e\\+06 S/s"):
        rec.add(capture(0.0, 0, rate=2e6), "scan", {})
    rec.close()


# --- playback -------------------------------------------------------------------------------

def play(path, **kw) -> SigmfSource:
    return SigmfSource(dataclasses.replace(ReceiverConfig(), source="sigmf", sigmf_path=str(path), **kw),
                       monotonic=lambda: 0.0)


def source_error(src) -> str:
    with pytest.raises(SourceError) as info:
        src.capture(1.0)
    msg = str(info.value)
    assert msg.startswith("receiver sigmf: ") and "\n" not in msg, msg
    return msg


def test_playback_returns_the_recorded_dwells_in_order_then_says_it_ran_out(tmp_path):
    rec = SigmfRecording(str(tmp_path), "s1", 1e6, 851e6, "x")
    caps = [capture(100.0 + i, i) for i in range(2)]
    for i, c in enumerate(caps):
        rec.add(c, "aim", {"t_start": c.t_start, "t_end": c.t_end, "carrier_bin": 300 + i})
    rec.close()
    src = play(rec.data_path)  # the data file names the recording too
    got = [src.capture(1.0) for _ in range(2)]
    assert [g.carrier_bin for g in got] == [300, 301] and [g.t_start for g in got] == [100.0, 101.0]
    np.testing.assert_array_equal(got[1].iq, caps[1].iq)
    assert "has run out of dwells (2 played" in source_error(src)
    assert src.status() == "ok"  # a new session's reset rewinds it
    src.reset()
    np.testing.assert_array_equal(src.capture(1.0).iq, caps[0].iq)


def test_a_recording_without_annotations_is_played_in_blocks_of_samples_per_dwell(tmp_path):
    raw = np.arange(2 * 300, dtype="<i2")  # ci16_le: I, Q, I, Q ...
    raw.tofile(tmp_path / "ext.sigmf-data")
    (tmp_path / "ext.sigmf-meta").write_text(json.dumps({
        "global": {"core:datatype": "ci16_le", "core:sample_rate": 2.4e6, "core:version": "1.2.0"},
        "captures": [{"core:sample_start": 0, "core:datetime": "2025-08-21T16:00:00Z"}], "annotations": []}))
    src = play(tmp_path / "ext.sigmf-meta", samples_per_dwell=128)
    a, b = src.capture(1.0), src.capture(1.0)
    assert a.iq.size == 128 and a.iq[1] == 2 + 3j and b.iq[0] == 256 + 257j
    assert b.t_start == pytest.approx(1755792000.0 + 128 / 2.4e6) and b.sample_rate_hz == 2.4e6
    assert "run out" in source_error(src)  # 300 samples: two whole blocks


@pytest.mark.parametrize("meta, words", [
    (None, ("no recording at", "rec.sigmf-meta is missing")),
    ("{not json", ("not valid SigMF metadata",)),
    ({"captures": []}, ("invalid metadata: no 'global'",)),
    ({"global": {"core:datatype": "ri16_le", "core:sample_rate": 1e6}}, ("'ri16_le' cannot be read", "cf32_le")),
    ({"global": {"core:datatype": "ci16", "core:sample_rate": 1e6}}, ("'ci16' cannot be read",)),
    ({"global": {"core:datatype": "cf32_le"}}, ("core:sample_rate is None",)),
    ({"global": {"core:datatype": "cf32_le", "core:sample_rate": 1e6},
      "annotations": [{"core:sample_start": 0, "core:sample_count": 5000}]}, ("annotation 0", "runs past", "4096")),
])
def test_a_bad_recording_is_one_clear_line(tmp_path, meta, words):
    np.zeros(4096, dtype="<c8").tofile(tmp_path / "rec.sigmf-data")
    if meta is not None:
        (tmp_path / "rec.sigmf-meta").write_text(meta if isinstance(meta, str) else json.dumps(meta))
    msg = source_error(play(tmp_path / "rec"))
    for w in words:
        assert w in msg, msg


# --- a recorded session, and its playback ----------------------------------------------------

@pytest.fixture
def stack(memory):
    memory.service("sim", "--speed", "0")
    for name in ("mount", "sdr", "ephemeris", "agent"):
        memory.service(name)
    return memory


@pytest.mark.parametrize("base", ["paper-m33.toml", "rfi-pulsed.toml"])
def test_a_recorded_session_validates_and_plays_back_the_same_snr_sequence(stack, tmp_path, base):
    iq_dir = tmp_path / "iq"
    scenario = load_scenario(scenario_file(tmp_path, base, scenario=WINDOW, agent={"record_iq": str(iq_dir)}))
    snrs = Collector(stack.transport(), KEYS.tm("sdr", "snr"))
    summary = run_track(stack.transport(), scenario, "fit", 3, show_status=False)
    assert summary["phase"] == "DONE" and summary["steps"] > 5
    live = list(snrs.items)
    snrs.close()
    metas = list(iq_dir.glob("*.sigmf-meta"))
    assert [m.name for m in metas] == [summary["session_id"] + ".sigmf-meta"]
    f = validated(metas[0])
    ann = f.get_annotations()
    assert len(ann) == len(live) > 20
    assert [a["beamlock:snr_db"] for a in ann] == [m.snr_db for m in live]
    # The RFI flags are in the recording: a radar's pulses flagged in about 30 % of rfi-pulsed's dwells.
    assert [(a["beamlock:flagged"], a["beamlock:quality"]) for a in ann] == [(m.flagged, m.quality) for m in live]
    hit = sum(a["beamlock:flagged"] > 0 for a in ann) / len(ann)
    assert (0.1 < hit < 0.5) if base == "rfi-pulsed.toml" else hit == 0.0
    assert {a["core:label"] for a in ann} == {"scan", "aim"}
    scan = next(a for a in ann if a["core:label"] == "scan")
    for k in ("commanded_x_deg", "commanded_y_deg", "measured_x_deg", "measured_y_deg"):
        assert isinstance(scan[f"beamlock:{k}"], float), k
    assert abs(scan["beamlock:commanded_x_deg"] - scan["beamlock:measured_x_deg"]) < 0.01
    st = stack.bus("st").request(KEYS.state("sdr"), timeout=10)
    assert isinstance(st, ServiceState) and st.state["recording"]["current"] is None  # stopped at the end
    assert st.state["recording"]["last"]["dwells"] == len(live)

    # Played back through an SDR service of its own: reset (as a session starts), then the same dwells.
    play_cfg = tmp_path / "play.toml"
    play_cfg.write_text(f'[receiver]\nsource = "sigmf"\nsigmf_path = "{metas[0]}"\n')
    other = MemoryStack()
    try:
        other.service("sdr", "--config", str(play_cfg))
        bus = other.bus("playback")
        for _ in range(3):  # a first go moves the playback and the averaged noise floor on...
            assert isinstance(bus.request(KEYS.cmd("sdr", "dwell"), DwellRequest(duration_s=1.0), timeout=10),
                              SnrMeasurement)
        # ...and the reset a session starts with puts both back.
        assert bus.request(KEYS.cmd("sdr", "reset"), Command(commander=bus.src), timeout=10).accepted
        replayed = []
        for a in ann:
            m = bus.request(KEYS.cmd("sdr", "dwell"), DwellRequest(duration_s=a["beamlock:duration_s"],
                                                                   label=a["core:label"]), timeout=10)
            assert isinstance(m, SnrMeasurement), m
            replayed.append(m)
        assert [m.snr_db for m in replayed] == [m.snr_db for m in live]  # exactly: same samples, same floor
        assert [(m.flagged, m.quality) for m in replayed] == [(m.flagged, m.quality) for m in live]  # the flags too
        assert [m.t_start for m in replayed] == [m.t_start for m in live]
        end = bus.request(KEYS.cmd("sdr", "dwell"), DwellRequest(duration_s=1.0), timeout=10)
        assert isinstance(end, Reply) and not end.accepted and "run out of dwells" in end.reason
    finally:
        other.close()


def test_a_bad_record_directory_refuses_the_start_and_changes_nothing(stack, tmp_path):
    (tmp_path / "plain-file").write_text("not a directory")
    scenario = load_scenario(scenario_file(tmp_path, scenario=WINDOW))
    bus = stack.bus("bad-dir")
    sim_before = bus.request(KEYS.state("sim"), timeout=10).state
    r = bus.request(KEYS.cmd("agent", "start"), AgentStart(scenario=scenario.to_dict(), policy="fit",
                                                           session_id="bad-dir",
                                                           record_iq=str(tmp_path / "plain-file")), timeout=30)
    assert isinstance(r, Reply) and not r.accepted
    assert "sdr refused the IQ recording" in r.reason and "is not a directory" in r.reason
    assert stack.running["agent"].core.state()["phase"] == "IDLE"
    assert bus.request(KEYS.state("sim"), timeout=10).state == sim_before  # the world was not (re)loaded
    assert bus.request(KEYS.state("sdr"), timeout=10).state["recording"] == {"current": None, "last": {}}
    bus.close()


def test_track_takes_record_iq_on_the_command_line():
    from beamlock.cli import build_parser

    args = build_parser().parse_args(["track", "--scenario", "s.toml", "--policy", "fit", "--record-iq", "iq"])
    assert args.record_iq == "iq"
