"""Real receivers behind the IQ source interface: the [receiver] -> driver mappings (pure, with each
device's limits), the missing AD9361 and RTL-SDR for real (the libraries are installed and fail at
once with no device), and an SDR service that starts without its receiver, refuses each dwell with
one line naming the device, retries at most once a second, and picks the receiver up when it comes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import SITE, scenario_file
from sdr_svc.sources import SourceError, make_source
from sdr_svc.sources.decimate import decimate, needed
from sdr_svc.sources.device import DeviceSource
from sdr_svc.sources.iio import iio_settings, open_iio
from sdr_svc.sources.rtl import open_rtlsdr, read_size, rtlsdr_settings
from shared.config import ConfigError, ReceiverConfig, load_config
from shared.protocol.keys import Keys
from shared.protocol.messages import AgentStart, DwellRequest, Reply, ServiceState
from shared.scenario import load_scenario

KEYS = Keys(SITE)


def rx(**kw) -> ReceiverConfig:
    return dataclasses.replace(ReceiverConfig(), **kw)


# --- the mappings ---------------------------------------------------------------------------

def test_iio_settings_map_the_receiver_to_pyadi_iio_attributes():
    s = iio_settings(rx(source="iio", sample_rate_hz=2.5e6, decimation=2, lo_hz=851e6, rf_bandwidth_hz=4e6,
                        gain_mode="manual", gain_db=50, samples_per_dwell=4096))
    assert s == {"sample_rate": 5_000_000, "rx_rf_bandwidth": 4_000_000, "rx_lo": 851_000_000,
                 "gain_control_mode_chan0": "manual", "rx_hardwaregain_chan0": 50.0,
                 "rx_buffer_size": needed(4096, 2)}
    assert list(s)[0] == "sample_rate"  # first: setting the rate reloads the FIR filters
    agc = iio_settings(rx(gain_mode="slow_attack"))
    assert agc["gain_control_mode_chan0"] == "slow_attack" and "rx_hardwaregain_chan0" not in agc
    assert agc["rx_rf_bandwidth"] == agc["sample_rate"] == 1_000_000  # bandwidth 0: the device rate


@pytest.mark.parametrize("kw, words", [
    (dict(lo_hz=60e6), ("lo_hz", "60 MHz", "70-6000 MHz")),
    (dict(lo_hz=6.1e9), ("lo_hz", "6100 MHz")),
    (dict(sample_rate_hz=40e6, decimation=2), ("sample_rate_hz", "80 MS/s", "0.521-61.44 MS/s")),
    (dict(sample_rate_hz=400e3), ("sample_rate_hz", "0.4 MS/s")),
    (dict(rf_bandwidth_hz=57e6, sample_rate_hz=60e6), ("rf_bandwidth_hz", "57 MHz", "0.2-56 MHz")),
    (dict(sample_rate_hz=60e6), ("rf_bandwidth_hz", "60 MHz")),
    (dict(gain_db=75.0), ("gain_db", "75 dB", "-3-71 dB")),
    (dict(gain_mode="auto"), ("gain_mode", "'auto'", "slow_attack")),
])
def test_iio_settings_refuse_what_an_ad9361_cannot_do(kw, words):
    with pytest.raises(ConfigError) as info:
        iio_settings(rx(**kw))
    msg = str(info.value)
    assert msg.startswith("[receiver] ") and "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_rtlsdr_settings_map_the_receiver_to_pyrtlsdr_properties():
    assert rtlsdr_settings(rx(sample_rate_hz=1.2e6, lo_hz=1420.405751768e6, gain_db=49.6, ppm=-3)) == {
        "sample_rate": 1_200_000, "center_freq": 1_420_405_752, "gain": 49.6, "freq_correction": -3}
    auto = rtlsdr_settings(rx(gain_mode="auto"))
    assert auto["gain"] == "auto" and "freq_correction" not in auto  # ppm 0: left alone (librtlsdr refuses it)
    assert rtlsdr_settings(rx(sample_rate_hz=250e3))["sample_rate"] == 250_000
    assert rtlsdr_settings(rx(sample_rate_hz=600e3, decimation=2))["sample_rate"] == 1_200_000
    assert read_size(2048) % 256 == 0 and read_size(2048) >= 2048


@pytest.mark.parametrize("kw, words", [
    (dict(lo_hz=20e6), ("lo_hz", "20 MHz", "24-1766 MHz")),
    (dict(lo_hz=2.4e9), ("lo_hz", "2400 MHz")),
    (dict(sample_rate_hz=3.3e6), ("sample_rate_hz", "3.3 MS/s", "0.900001-3.2")),
    (dict(sample_rate_hz=500e3), ("sample_rate_hz", "0.5 MS/s")),  # in the RTL2832U's gap
    (dict(gain_db=55.0), ("gain_db", "55 dB", "0-50 dB")),
    (dict(gain_mode="fast_attack"), ("gain_mode", "manual, auto")),
])
def test_rtlsdr_settings_refuse_what_a_dongle_cannot_do(kw, words):
    with pytest.raises(ConfigError) as info:
        rtlsdr_settings(rx(**kw))
    msg = str(info.value)
    assert msg.startswith("[receiver] ") and "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_receiver_keys_load_from_toml_and_bad_ones_name_section_and_key(tmp_path):
    p = tmp_path / "r.toml"
    p.write_text('[receiver]\nsource = "iio"\nuri = "usb:1.2.5"\nlo_hz = 1.0e9\ngain_mode = "hybrid"\n')
    r = load_config(p).receiver
    assert (r.source, r.uri, r.lo_hz, r.gain_mode) == ("iio", "usb:1.2.5", 1e9, "hybrid")
    p.write_text('[receiver]\nsource = "hackrf"\n')
    with pytest.raises(ConfigError, match=r"\[receiver\].*source.*iio"):
        load_config(p)


def test_a_source_is_checked_at_start_so_a_bad_setting_never_waits_for_a_dwell():
    with pytest.raises(ConfigError, match="lo_hz"):
        make_source("rtlsdr", None, rx(source="rtlsdr", lo_hz=3e9))


def test_decimation_keeps_the_channel_and_rejects_what_would_alias():
    fs, n, d = 4e6, 1024, 4
    t = np.arange(needed(n, d)) / fs
    inband = np.exp(2j * np.pi * 50e3 * t)   # in the 1 MS/s channel
    alias = np.exp(2j * np.pi * 1.05e6 * t)  # folds onto 50 kHz if not filtered
    y_in, y_alias = decimate(inband, n, d), decimate(alias, n, d)
    assert y_in.size == y_alias.size == n and y_in.dtype == np.complex64
    assert np.mean(np.abs(y_in) ** 2) == pytest.approx(1.0, rel=0.01)
    assert np.mean(np.abs(y_alias) ** 2) < 1e-4  # 40 dB down at least


# --- missing devices, for real --------------------------------------------------------------

@pytest.mark.sdr_libs
def test_no_ad9361_is_one_line_naming_the_uri():
    with pytest.raises(SourceError) as info:
        open_iio(rx(source="iio", uri="ip:127.0.0.1"))
    assert str(info.value) == "receiver iio: no AD9361 answers at ip:127.0.0.1 (No device found)"


@pytest.mark.sdr_libs
def test_no_rtlsdr_is_one_line_naming_the_device():
    with pytest.raises(SourceError) as info:
        open_rtlsdr(rx(source="rtlsdr", device_index=3))
    msg = str(info.value)
    assert msg.startswith("receiver rtlsdr: no RTL-SDR at device index 3 (") and "\n" not in msg
    with pytest.raises(SourceError, match="no RTL-SDR at serial BEAMLOCK1"):
        open_rtlsdr(rx(source="rtlsdr", serial="BEAMLOCK1"))


class FakeClock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t

    def sleep(self, s):
        self.t += s


class FakeDriver:
    """A device that answers: a carrier on bin 256."""

    def read(self, n):
        return np.exp(2j * np.pi * 256 * np.arange(n) / 2048)

    def close(self):
        pass


def test_a_missing_device_is_retried_at_most_once_a_second_and_picked_up_when_it_comes():
    clock, tries, present = FakeClock(), [], [False]

    def opener():
        tries.append(clock.t)
        if not present[0]:
            raise SourceError("receiver iio: no AD9361 answers at ip:10.0.0.9 (No device found)")
        return FakeDriver()

    src = DeviceSource("iio", rx(source="iio"), opener, clock=clock, sleep=clock.sleep, monotonic=clock)
    for _ in range(3):
        with pytest.raises(SourceError, match="ip:10.0.0.9"):
            src.capture(0.5)
    assert len(tries) == 1  # the refusals within the second did not ask the device again
    clock.t += 1.0
    present[0] = True
    assert src.status() == "ok" and len(tries) == 2
    cap = src.capture(2.0)
    assert cap.iq.size == 2048 and cap.carrier_bin == 256 and cap.t_start == 1001.0
    assert cap.t_end == pytest.approx(1003.0)  # the dwell lasted what it was asked for


# --- the service without its receiver -------------------------------------------------------

@pytest.fixture
def iio_config(tmp_path):
    p = tmp_path / "iio.toml"
    p.write_text('[receiver]\nsource = "iio"\nuri = "ip:127.0.0.1"\n')
    return p


@pytest.mark.sdr_libs
def test_the_sdr_service_starts_without_its_receiver_and_refuses_each_dwell_naming_it(memory, iio_config):
    memory.service("sdr", "--config", str(iio_config))
    bus = memory.bus("rx-test")
    line = "receiver iio: no AD9361 answers at ip:127.0.0.1 (No device found)"
    for _ in range(3):
        r = bus.request(KEYS.cmd("sdr", "dwell"), DwellRequest(duration_s=0.01, label="scan"), timeout=10)
        assert isinstance(r, Reply) and not r.accepted and r.reason == line
    st = bus.request(KEYS.state("sdr"), timeout=10)
    assert isinstance(st, ServiceState) and st.state["device"] == line and st.state["dwells"] == 0
    bus.close()


@pytest.mark.sdr_libs
def test_the_agent_refuses_a_session_whose_receiver_is_missing_and_changes_nothing(memory, tmp_path):
    path = scenario_file(tmp_path, receiver={"source": "rtlsdr", "device_index": 7})
    memory.service("sim", "--speed", "0")
    memory.service("mount")
    memory.service("sdr", "--config", str(path))
    agent = memory.service("agent", "--sessions", str(tmp_path / "sessions"))
    bus = memory.bus("rx-agent")
    r = bus.request(KEYS.cmd("agent", "start"), AgentStart(scenario=load_scenario(path).to_dict(), policy="fit"),
                    timeout=30)
    assert isinstance(r, Reply) and not r.accepted
    assert r.reason.startswith("sdr: receiver rtlsdr: no RTL-SDR at device index 7 (") and "\n" not in r.reason
    assert agent.core.state()["phase"] == "IDLE" and not (tmp_path / "sessions").exists()
    bus.close()
