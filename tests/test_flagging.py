"""RFI in the simulated IQ ([sim.rfi], shared/physics/interference.py) and the SDR's flagger
(sdr_svc/flagging.py) with the estimate without what it flags (sdr_svc/estimator.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import ROOT
from sdr_svc.estimator import SnrEstimator, estimate_snr
from sdr_svc.flagging import _gamma_tail, flag_dwell, sum_threshold, window_threshold
from shared.config import ConfigError, SimRfiConfig
from shared.physics.interference import Impairments, enabled
from shared.scenario import load_scenario, replace_receiver

N, K = 2048, 256


def _dwell(rng, snr=1000.0):
    beacon = np.sqrt(snr) * np.exp(1j * (2 * np.pi * K * np.arange(N) / N + rng.uniform(0, 2 * np.pi)))
    noise = (rng.standard_normal(N) + 1j * rng.standard_normal(N)) * np.sqrt(0.5)
    return beacon, noise


def test_window_thresholds_are_the_exact_noise_quantiles():
    for m in (1, 2, 8, 64):
        chi = window_threshold(m, N)
        assert _gamma_tail(m, chi * m) == pytest.approx(1e-4 / N, rel=1e-3)
    assert window_threshold(1, N) == pytest.approx(-np.log(1e-4 / N), rel=1e-6)  # one exponential, exactly
    assert [window_threshold(m, N) for m in (1, 2, 4)] == sorted([window_threshold(m, N) for m in (1, 2, 4)], reverse=True)


def test_sum_threshold_flags_a_run_and_not_its_neighbours():
    v = np.ones(512)
    v[100:110] = 5.0  # a run no single sample of which passes chi_1
    got = sum_threshold(v)
    assert got[100:110].all() and got.sum() <= 14 and not got[:98].any() and not got[112:].any()  # edges: a window's


def test_clean_dwells_are_almost_never_flagged():
    rng = np.random.default_rng(5)
    flagged = [flag_dwell(sum(_dwell(rng, 10 ** rng.uniform(-1, 3))), K) for _ in range(400)]
    assert sum(f.any for f in flagged) <= 4  # <= 1 % of the dwells (the thresholds' design: ~0.07 %)
    assert np.median([f.quality for f in flagged]) == 1.0


def _truth_scores(kind: str, cfg: SimRfiConfig, dwells: int = 80):
    rng = np.random.default_rng(9)
    imp = Impairments(cfg, 1e6, 0.0)
    tp = fp = fn = 0
    for i in range(dwells):
        iq, truth = imp.apply(*_dwell(rng), K, float(i), float(i) + 1.0)
        f = flag_dwell(iq, K)
        got, strong, some = ((f.time, truth.strong_samples(), truth.sample_inr > 0) if kind == "pulses"
                             else (f.bins, truth.strong_bins(), truth.bin_inr >= 0.5))
        tp, fn, fp = tp + np.sum(got & strong), fn + np.sum(strong & ~got), fp + np.sum(got & ~some)
    return tp / (tp + fn), tp / (tp + fp)


def test_radar_pulses_are_found_with_their_known_mask():
    recall, precision = _truth_scores("pulses", SimRfiConfig(pulse_width_us=20.0, pulse_inr_db=20.0))
    assert recall >= 0.95 and precision >= 0.95, (recall, precision)


def test_a_carrier_is_found_in_the_spectrum():
    recall, precision = _truth_scores("carrier", SimRfiConfig(carrier_duty=1.0, carrier_offset_hz=50.3e3,
                                                              carrier_inr_db=-10.0))
    assert recall >= 0.95 and precision >= 0.9, (recall, precision)


def test_the_estimate_without_the_pulses_is_the_clean_one():
    rng = np.random.default_rng(3)
    beacon, noise = _dwell(rng)
    clean = estimate_snr((beacon + noise).astype(np.complex64), K)
    iq, _ = Impairments(SimRfiConfig(pulse_width_us=20.0, pulse_inr_db=60.0), 1e6, 0.0).apply(beacon, noise, K, 0, 1)
    raw = SnrEstimator(K, floor_dwells=1, flagging=False)(iq)
    fixed = SnrEstimator(K, floor_dwells=1, flagging=True)(iq)
    assert raw.snr_linear < 0.1 * clean.snr_linear  # the pulses raised the floor a hundredfold
    assert fixed.snr_linear == pytest.approx(clean.snr_linear, rel=0.01)
    assert 0.015 < fixed.flagged < 0.1 and fixed.quality == pytest.approx(1 - fixed.flagged, abs=0.05)


def test_a_carrier_on_the_beacon_leaves_no_quality():
    rng = np.random.default_rng(4)
    iq, _ = Impairments(SimRfiConfig(carrier_duty=1.0, carrier_offset_hz=0.6 * 1e6 / N, carrier_inr_db=10.0),
                        1e6, 0.0).apply(*_dwell(rng), K, 0, 1)
    est = SnrEstimator(K)(iq)
    assert est.quality == 0.0 and est.flagged_bins > 0


def test_flagging_changes_nothing_on_a_clean_dwell():
    rng = np.random.default_rng(6)
    on, off = SnrEstimator(K), SnrEstimator(K, flagging=False)
    for _ in range(20):
        iq = sum(_dwell(rng, 500.0)).astype(np.complex64)
        a, b = on(iq), off(iq)
        assert (a.snr_linear, a.noise_power, a.quality, a.flagged) == (b.snr_linear, b.noise_power, 1.0, 0.0)


def test_impairments_draw_from_their_own_generators():
    rng = np.random.default_rng(7)
    beacon, noise = _dwell(rng)
    pulses = SimRfiConfig(pulse_width_us=10.0, pulse_inr_db=20.0, seed=3)
    a, ta = Impairments(pulses, 1e6, 0.0).apply(beacon, noise, K, 0, 1)
    b, _ = Impairments(dataclasses.replace(pulses, carrier_duty=1.0), 1e6, 0.0).apply(beacon, noise, K, 0, 1)
    again, _ = Impairments(pulses, 1e6, 0.0).apply(beacon, noise, K, 0, 1)
    assert np.array_equal(a, again)
    # The carrier added nothing to the pulses' draws: b - a is the carrier alone (a pure tone).
    tone = (b - a).astype(complex)
    assert np.allclose(np.abs(tone), np.abs(tone).mean(), rtol=1e-3)
    # Outside the pulses the samples are the clean ones.
    quiet = ta.sample_inr == 0
    assert np.allclose(a[quiet], (beacon + noise).astype(np.complex64)[quiet])
    assert enabled(SimRfiConfig()) == () and enabled(pulses) == ("pulses",)


def test_gain_drift_and_scintillation():
    imp = Impairments(SimRfiConfig(gain_ramp_db_per_h=1.0), 1e6, 100.0)
    assert imp.gain(100.0 + 3600.0) == pytest.approx(10 ** 0.1)
    sc = Impairments(SimRfiConfig(scint_index=0.3, scint_time_s=5.0), 1e6, 0.0)
    s = np.array([sc.scintillation(4.0 * i) for i in range(4000)])
    assert s.mean() == pytest.approx(1.0, abs=0.05) and s.std() / s.mean() == pytest.approx(0.3, abs=0.05)
    assert np.corrcoef(s[:-1], s[1:])[0, 1] > 0.2  # correlated over scint_time_s, dwell to dwell


def test_rfi_configuration_is_checked(tmp_path):
    base = (ROOT / "scenarios" / "rfi-pulsed.toml").read_text()
    for text, named in ((base.replace("pulse_inr_db = 40.0", "pulse_inr_db = 400.0"), "pulse_inr_db"),
                        (base + "pulse_colour = 1\n", "pulse_colour")):
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(ConfigError, match=named):
            load_scenario(tmp_path / "bad.toml")


@pytest.mark.parametrize("name", ["rfi-pulsed", "rfi-carrier", "gain-drift", "rfi-all", "thaicom4-scint"])
def test_the_interference_scenarios_load(name):
    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    assert enabled(sc.config.sim.rfi) and sc.config.receiver.flagging


def test_flagging_keeps_a_pulsed_session_at_its_clean_figures():
    """rfi-pulsed in process, with the flagger and without: the flagged run keeps paper-m33's figures."""
    from beamlock.inprocess import run_inprocess

    def run(name, flagging=True):
        sc = replace_receiver(load_scenario(ROOT / "scenarios" / f"{name}.toml"), flagging=flagging)
        return run_inprocess(sc, "conscan", 1)

    clean, flagged, unflagged = run("paper-m33"), run("rfi-pulsed"), run("rfi-pulsed", flagging=False)
    assert flagged["mae_deg"] < 1.05 * clean["mae_deg"] and flagged["efficiency"] > clean["efficiency"] - 0.005
    assert unflagged["mae_deg"] > 1.5 * clean["mae_deg"] and unflagged["efficiency"] < clean["efficiency"] - 0.02


def test_a_doubted_dwell_reaches_no_tracker():
    from agent_svc.policies.base import Dwell, step_arrays

    _, snr, _ = step_arrays([Dwell(0, 0, 900.0, 29.5, 1.0), Dwell(0, 0, 900.0, 29.5, 2.0, quality=0.2),
                             Dwell(0, 0, 900.0, 29.5, 3.0, quality=0.9)])
    assert snr[0, 0] == 900.0 and np.isnan(snr[0, 1]) and snr[0, 2] == 900.0


def test_doubt_keeps_a_carrier_crossing_the_beacon_from_the_fits():
    """rfi-carrier in process with conscan, the flagger on, the trackers doubting and not ([agent]
    doubt): doubting, the dwells with the carrier under the beacon are left out; not, they pull the
    fits off."""
    from beamlock.inprocess import run_inprocess

    def run(name, doubt=True):
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        return run_inprocess(dataclasses.replace(sc, agent=dataclasses.replace(sc.agent, doubt=doubt)), "conscan", 1)

    clean, doubting, credulous = run("paper-m33"), run("rfi-carrier"), run("rfi-carrier", doubt=False)
    assert doubting["mae_deg"] < 2.0 * clean["mae_deg"] and doubting["efficiency"] > clean["efficiency"] - 0.01
    assert credulous["mae_deg"] > 2.0 * doubting["mae_deg"] and credulous["efficiency"] < doubting["efficiency"] - 0.03
