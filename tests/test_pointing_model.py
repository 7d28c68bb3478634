"""The pointing model (shared/physics/pointing_model.py), its fit (shared/physics/pointing_fit.py) and learning it
while tracking (agent_svc/pointing.py): the terms are the physical imperfections they name, the fit
recovers a model from noisy samples with honest errors and says when it cannot, and closed-loop
sessions on a mount with a position-dependent model teach `program` to point."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agent_svc.pointing import PointingFileError, PointingLearner, load
from beamlock.inprocess import run_inprocess
from conftest import SITE, scenario_file
from shared.physics import coords
from shared.config import ConfigError
from shared.protocol.keys import Keys
from shared.protocol.messages import AgentStart, Reply
from shared.physics.pointing_fit import (PointingDataError, PointingFit, PointingSamples, UndeterminedTerms,
                                 fit_determined, fit_samples)
from shared.physics.pointing_model import (TERMS, PointingModel, PointingModelError, axes_to_sky, design_matrix,
                                   offsets, offsets_per_mount)
from shared.scenario import from_dict, load_scenario
from sim_svc.world import World

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "pointing-model.toml"
GEOMETRIES = ("xy", "azel")
COEFFS = {"xy": dict(zip(TERMS["xy"], (0.2, -0.15, 0.1, 0.05, -0.08, 0.06, 0.12))),
          "azel": dict(zip(TERMS["azel"], (0.2, -0.15, 0.1, 0.05, -0.08, 0.06, 0.12)))}


def sky_axes(geometry: str, rng, n: int):
    """Axis angles spread over the sky a mount of the geometry tracks (El 15-80 deg)."""
    if geometry == "xy":
        return rng.uniform(-60, 60, n), rng.uniform(-60, 60, n)
    return rng.uniform(0, 360, n), rng.uniform(15, 80, n)


# =============================================================== the model's algebra

@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_zero_coefficients_give_no_offset(geometry):
    a1, a2 = sky_axes(geometry, np.random.default_rng(1), 50)
    for model in (PointingModel(geometry), PointingModel(geometry, {t: 0.0 for t in TERMS[geometry]})):
        d1, d2 = model.offsets(a1, a2)
        assert np.all(d1 == 0) and np.all(d2 == 0)
        b1, b2 = model.beam_axes(a1, a2)
        assert np.array_equal(b1, a1) and np.array_equal(b2, a2)


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_each_terms_partials_match_finite_differences(geometry):
    rng = np.random.default_rng(2)
    a1, a2 = sky_axes(geometry, rng, 40)
    c = rng.normal(0, 0.2, len(TERMS[geometry]))
    D = design_matrix(geometry, a1, a2)
    assert D.shape == (40, 2, len(TERMS[geometry]))
    h = 1e-3
    for k, term in enumerate(TERMS[geometry]):
        up, down = c.copy(), c.copy()
        up[k] += h
        down[k] -= h
        numeric = (np.stack(offsets(geometry, a1, a2, up), -1) - np.stack(offsets(geometry, a1, a2, down), -1)) / (2 * h)
        np.testing.assert_allclose(D[..., k], numeric, atol=1e-9, err_msg=term)
    # ...and the offsets are the design matrix times the coefficients, by name or by vector.
    by_name = offsets(geometry, a1, a2, dict(zip(TERMS[geometry], c)))
    np.testing.assert_allclose(np.stack(by_name, -1), D @ c, atol=1e-12)


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_many_mounts_at_once_give_each_its_own_models_offsets(geometry):
    # The training env's dishes each have their own model: row i is mount i's offsets, nothing shared.
    rng = np.random.default_rng(21)
    a1, a2 = sky_axes(geometry, rng, 30)
    c = rng.uniform(-0.3, 0.3, size=(30, len(TERMS[geometry])))
    d1, d2 = offsets_per_mount(geometry, a1, a2, c)
    for i in range(30):
        e1, e2 = offsets(geometry, a1[i], a2[i], c[i])
        assert (d1[i], d2[i]) == pytest.approx((e1, e2), abs=1e-12)
    with pytest.raises(PointingModelError, match=r"coefficients of shape \(n, 7\)"):
        offsets_per_mount(geometry, a1, a2, c[:, :5])


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_one_position_gives_what_an_array_of_them_gives(geometry):
    # The simulator asks one position at a time (a plain-float path): the same numbers, the pole too.
    model = PointingModel(geometry, COEFFS[geometry])
    a1, a2 = sky_axes(geometry, np.random.default_rng(12), 50)
    a1, a2 = np.append(a1, [10.0, -10.0]), np.append(a2, [89.9, -90.0] if geometry == "xy" else [90.0, 89.5])
    if geometry == "xy":
        a1, a2 = a2, a1  # the xy pole is X = +-90 (axis 1)
    many = np.stack(model.offsets(a1, a2), -1)
    one = np.array([model.offsets(float(x), float(y)) for x, y in zip(a1, a2)])
    np.testing.assert_allclose(one, many, atol=1e-12, rtol=1e-12)
    assert np.all(np.isfinite(one))


def _rotate(v, w):
    """v turned by the small rotation vector w (radians), exactly (Rodrigues)."""
    th = np.linalg.norm(w)
    k = w / th
    return v * math.cos(th) + np.cross(k, v) * math.sin(th) + k * np.dot(k, v) * (1 - math.cos(th))


E, N, U = np.eye(3)
FRAMES = {"xy": (U, N, E), "azel": (N, E, U)}  # (A, B, P): P along the first axis (shared/physics/pointing_model.py)


def exact_beam(geometry: str, p: float, s: float, role: str, c: float) -> np.ndarray:
    """The beam (east, north, up) of a mount with one imperfection of c degrees, built from the
    physics (not from the model's formulas): p, s the first and second axis' angles."""
    A, B, P = FRAMES[geometry]
    p, s, c = math.radians(p), math.radians(s), math.radians(c)
    d0 = math.cos(p) * A + math.sin(p) * B        # the beam at s = 0
    S = -math.sin(p) * A + math.cos(p) * B        # the second axis
    if role == "nonperpendicularity":             # the axes' angle is 90 deg + c
        d = math.cos(s) * d0 + math.sin(s) * np.cross(math.cos(c) * S - math.sin(c) * P, d0)
    else:
        d = math.cos(s) * d0 + math.sin(s) * P
    if role == "collimation":                     # the beam leans by c along the second axis
        d = math.cos(c) * d + math.sin(c) * S
    elif role == "tilt_north":                    # xy: the Y axis' east end to the north; azel: the top to the north
        d = _rotate(d, c * (U if geometry == "xy" else -E))
    elif role == "tilt_cross":                    # xy: the east end up; azel: the top to the east
        d = _rotate(d, c * (-N if geometry == "xy" else N))
    elif role == "droop":                         # the beam sags towards the horizon by c cos El
        d = d - c * (U - np.dot(U, d) * d)
    return d / np.linalg.norm(d)


ROLES = {"collimation": 2, "nonperpendicularity": 3, "tilt_north": 4, "tilt_cross": 5, "droop": 6}


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize("role", sorted(ROLES))
def test_each_term_is_the_imperfection_it_names_to_first_order(geometry, role):
    term = TERMS[geometry][ROLES[role]]
    rng = np.random.default_rng(3)
    c = 0.05
    worst, moved = 0.0, 0.0
    for _ in range(100):
        p = rng.uniform(-70, 70) if geometry == "xy" else rng.uniform(0, 360)
        s = rng.uniform(-70, 70) if geometry == "xy" else rng.uniform(5, 75)
        a1, a2 = (s, p) if geometry == "xy" else (p, s)
        x, y = axes_to_sky(geometry, *PointingModel(geometry, {term: c}).beam_axes(a1, a2))
        ex, ey = coords.enu_to_xy(exact_beam(geometry, p, s, role, c))
        worst = max(worst, coords.separation_deg(x, y, float(ex), float(ey)))
        moved = max(moved, coords.separation_deg(*axes_to_sky(geometry, a1, a2), float(ex), float(ey)))
    # The imperfection moves the beam by about c (a wrong sign or shape would miss by that); the model
    # follows it to second order in c (here c^2 tan^2 s, a few 1e-4 deg).
    assert moved > 0.5 * c
    assert worst < 0.02 * c, f"{term}: off the exact imperfection by {worst:.2e} deg"


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_the_command_for_a_direction_puts_the_beam_on_it(geometry):
    model = PointingModel(geometry, COEFFS[geometry])
    rng = np.random.default_rng(4)
    for a1, a2 in zip(*sky_axes(geometry, rng, 20)):
        x, y = axes_to_sky(geometry, a1, a2)
        cx, cy = model.command_for(float(x), float(y))
        assert coords.separation_deg(cx, cy, x, y) > 0.05  # it does correct...
        c1, c2 = (cx, cy) if geometry == "xy" else coords.xy_to_azel(cx, cy)
        bx, by = axes_to_sky(geometry, *model.beam_axes(c1, c2))
        assert coords.separation_deg(bx, by, x, y) < 1e-6  # ...onto the direction


def test_unknown_terms_and_geometries_are_errors_that_list_the_known():
    with pytest.raises(PointingModelError, match="known: IA, IE, CA, NPAE, AN, AE, TF"):
        PointingModel("azel", {"IX": 0.1})
    with pytest.raises(PointingModelError, match="known: xy, azel"):
        offsets("equatorial", 0.0, 0.0, {})
    with pytest.raises(PointingModelError, match="no finite coefficient"):
        PointingModel("xy", {"IX": float("nan")})


def test_the_world_points_the_beam_through_the_simulated_model():
    sc = load_scenario(SCENARIO)
    world = World(sc)
    model = PointingModel.from_sim(sc.config.sim, "xy")
    assert model.coefficients == {"IX": 0.35, "IY": -0.3, "C": 0.2, "NP": 0.15, "TN": -0.15, "TU": 0.1, "TF": 0.25}
    for axes in ((20.0, 30.0), (-40.0, 10.0), (5.0, -45.0)):
        bx, by = world.beam_xy(np.array(axes))
        d1, d2 = model.offsets(*axes)
        assert (bx, by) == pytest.approx((axes[0] + d1, axes[1] + d2), abs=1e-12)
        assert 0.05 < coords.separation_deg(bx, by, *axes) < 0.8  # the model moves the beam


def test_the_training_env_points_each_dish_through_its_own_drawn_model():
    """`rl` trains over pointing-model errors: each episode's dish has a model drawn term by term, and
    its beam lands where the world's would with that model."""
    import dataclasses

    from trainer_svc.env import EnvConfig
    from trainer_svc.schedule_env import ScheduleBatch

    cfg = EnvConfig(mode="scheduled", reward="signal", episode_steps=8, pointing_terms_deg=0.2)
    b = ScheduleBatch(12, cfg, seed=4)
    b.reset()
    assert b.pointing_terms.shape == (12, 7) and np.abs(b.pointing_terms).max() <= 0.2
    assert len({tuple(r) for r in b.pointing_terms}) == 12          # a model per dish
    axes = np.stack(sky_axes("xy", np.random.default_rng(3), 12), -1)
    beam = b.beam_xy(axes)
    for i in range(12):
        model = PointingModel("xy", dict(zip(TERMS["xy"], b.pointing_terms[i])))
        assert tuple(beam[i]) == pytest.approx(model.beam_axes(*axes[i]), abs=1e-12)
    # Off (the default), the beam is where the axes are.
    off = ScheduleBatch(12, dataclasses.replace(cfg, pointing_terms_deg=0.0), seed=4)
    off.reset()
    assert not off.pointing_terms.any() and np.array_equal(off.beam_xy(axes), axes)
    for bad in (-0.1, float("nan"), 6.0):
        with pytest.raises(ValueError, match="pointing_terms_deg (= .* is out of range|must be a finite)"):
            ScheduleBatch(2, dataclasses.replace(cfg, pointing_terms_deg=bad))


def test_a_bad_pointing_term_in_the_scenario_names_section_and_key(tmp_path):
    raw = load_scenario(SCENARIO).to_dict()
    raw["sim"]["pointing"]["droop_deg"] = 7.0
    with pytest.raises(ConfigError, match=r"\[sim.pointing\] field 'droop_deg' = 7.0 is out of range"):
        from_dict(raw)
    raw["sim"]["pointing"] = {"sag_deg": 0.1}
    with pytest.raises(ConfigError, match=r"\[sim.pointing\]: unknown key\(s\) sag_deg"):
        from_dict(raw)
    raw = load_scenario(SCENARIO).to_dict()
    raw["agent"]["pointing_model"] = "../elsewhere.json"
    with pytest.raises(ConfigError, match=r"\[agent\] pointing_model = '../elsewhere.json' must be a file name"):
        from_dict(raw)


# =============================================================== the fit

def synthetic(geometry: str, seed: int, sessions: int = 12, per_session: int = 60, noise_deg: float = 0.005,
              rho: float = 0.0) -> PointingSamples:
    """Samples of COEFFS[geometry] on short tracks over the sky, with Gaussian (AR(1) along a track) noise."""
    rng = np.random.default_rng(seed)
    s = PointingSamples(geometry)
    for k in range(sessions):
        (s1,), (s2,) = sky_axes(geometry, rng, 1)
        e = np.zeros(2)
        for i in range(per_session):
            a1, a2 = s1 + 0.05 * i, s2 + 0.02 * i  # a track: the sky moves under the session
            d1, d2 = offsets(geometry, a1, a2, COEFFS[geometry])
            e = rho * e + math.sqrt(1 - rho**2) * rng.normal(0, noise_deg, 2)
            # The noise is on the sky: the first axis' offset is worth cos s of it.
            first_cos = math.cos(math.radians(a1 if geometry == "xy" else a2))
            n1, n2 = (e[0], e[1] / first_cos) if geometry == "xy" else (e[0] / first_cos, e[1])
            s.add(a1, a2, d1 + n1, d2 + n2, t=float(i), session=f"s{k}")
    return s


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_the_fit_recovers_the_coefficients_within_their_standard_errors(geometry, rho):
    fit = fit_samples(synthetic(geometry, seed=5, rho=rho))
    assert fit.terms == TERMS[geometry] and fit.outliers == 0
    assert fit.rms_deg == pytest.approx(0.005, rel=0.15)
    for term, true in COEFFS[geometry].items():
        se = fit.std_errors[term]
        assert 0 < se < 0.02, term
        assert abs(fit.coefficients[term] - true) < 3 * se, f"{term}: {fit.coefficients[term]:.4f} vs {true} +- {se:.4f}"
    # Correlated errors along a track are fewer independent samples: the errors say so.
    if rho:
        plain = fit_samples(synthetic(geometry, seed=5, rho=0.0))
        assert fit.tau > 5 and fit.std_errors[TERMS[geometry][0]] > 2 * plain.std_errors[TERMS[geometry][0]]
    else:
        assert fit.tau < 1.5


@pytest.mark.slow
def test_the_errors_are_honest_over_many_draws():
    # z = (fit - truth) / se over 40 independent draws of correlated samples: about unit variance.
    z = []
    for seed in range(40):
        fit = fit_samples(synthetic("xy", seed=100 + seed, sessions=10, per_session=40, rho=0.8))
        z.extend((fit.coefficients[t] - v) / fit.std_errors[t] for t, v in COEFFS["xy"].items())
    assert 0.7 < float(np.std(z)) < 1.4 and abs(float(np.mean(z))) < 0.25


def test_outliers_are_left_out():
    s = synthetic("xy", seed=6)
    clean = fit_samples(s)
    for i in range(5):  # a tracker that lost the source for a few steps
        s.add(10.0 + i, 20.0, 1.5, -2.0, session="lost")
    fit = fit_samples(s)
    assert fit.outliers == 5 and fit.samples == len(s) - 5
    for t in TERMS["xy"]:
        assert fit.coefficients[t] == pytest.approx(clean.coefficients[t], abs=1e-9)


def test_samples_that_cannot_determine_a_term_say_which():
    s = PointingSamples("xy")
    with pytest.raises(UndeterminedTerms, match="0 sample"):
        fit_samples(s)
    for i in range(80):  # one short track: every term but the index offsets is nearly constant on it
        a1, a2 = 10 + 0.01 * i, 20 + 0.01 * i
        d1, d2 = offsets("xy", a1, a2, COEFFS["xy"])
        s.add(a1, a2, d1, d2, session="one")
    with pytest.raises(UndeterminedTerms, match=r"cannot determine term\(s\) .*condition number") as exc:
        fit_samples(s)
    assert set(exc.value.terms) <= set(TERMS["xy"]) and exc.value.terms
    # The index offsets alone are determined, and fit_determined keeps what it can.
    index = fit_samples(s, ["IX", "IY"])
    assert index.terms == ("IX", "IY")
    fit, left_out = fit_determined(s)
    assert fit is not None and {"IX", "IY"} <= set(fit.terms) and left_out
    assert set(fit.terms) | set(left_out) == set(TERMS["xy"])
    with pytest.raises(PointingModelError, match="unknown term"):
        fit_samples(s, ["IX", "XX"])
    # With a tracker's noise, what one track leaves determined is the index offsets: the other terms'
    # errors are far over MAX_STD_ERROR_DEG, and a model of them would point worse elsewhere.
    noisy, rng = PointingSamples("xy"), np.random.default_rng(10)
    for a1, a2, d1, d2 in zip(s.axis1_deg, s.axis2_deg, s.d1_deg, s.d2_deg):
        noisy.add(a1, a2, d1 + rng.normal(0, 0.005), d2 + rng.normal(0, 0.005), session="one")
    fit, left_out = fit_determined(noisy)
    assert fit.terms == ("IX", "IY") and set(left_out) == set(TERMS["xy"][2:])


def test_samples_and_fits_read_back_and_damage_is_named():
    s = synthetic("azel", seed=7, sessions=10, per_session=10)
    back = PointingSamples.from_dict(json.loads(json.dumps(s.to_dict())))
    assert back == s
    fit = fit_samples(s)
    assert PointingFit.from_dict(json.loads(json.dumps(fit.to_dict()))) == fit
    raw = s.to_dict()
    raw["d1_deg"][3] = "0.1"
    with pytest.raises(PointingDataError, match="d1_deg must hold finite numbers"):
        PointingSamples.from_dict(raw)
    raw = s.to_dict()
    raw["t"].pop()
    with pytest.raises(PointingDataError, match="differ in length"):
        PointingSamples.from_dict(raw)
    assert not s.add(1.0, float("nan"), 0.0, 0.0)


# =============================================================== learning it while tracking

def session_scenario(target: str, start: str, minutes: int, pointing_model: str | None = "pm.json",
                     geometry: str = "xy"):
    """scenarios/pointing-model.toml on another source and window (and with or without the model)."""
    import datetime as dt

    raw = load_scenario(SCENARIO).to_dict()
    t0 = dt.datetime.fromisoformat(start)
    raw["scenario"].update(start=start, end=(t0 + dt.timedelta(minutes=minutes)).isoformat())
    raw["target"] = {"kind": "catalog", "name": target}
    if pointing_model:
        raw["agent"]["pointing_model"] = pointing_model
    else:
        raw["agent"].pop("pointing_model", None)
    raw["mount"]["geometry"] = geometry
    return from_dict(raw)


# Twenty-minute tracks spread over the sky from KMITL (X from -50 to +50 deg, Y from -50 to +55).
LEARN = [("Sgr A*", "2025-08-21T19:30:00+07:00"), ("Cyg A", "2025-08-21T18:00:00+07:00"),
         ("Vir A", "2025-08-21T18:00:00+07:00"), ("Cas A", "2025-08-22T02:00:00+07:00"),
         ("Tau A", "2025-08-22T04:00:00+07:00"), ("Orion A", "2025-08-22T05:00:00+07:00"),
         ("Sgr A*", "2025-08-21T22:30:00+07:00"), ("Cyg A", "2025-08-22T00:30:00+07:00"),
         ("Cas A", "2025-08-21T22:00:00+07:00"), ("Cyg A", "2025-08-21T21:00:00+07:00")]
UNSEEN = ("M33", "2025-08-22T00:30:00+07:00")  # X +42, Y +30: between the tracks, never tracked itself


@pytest.mark.slow
def test_closed_loop_sessions_learn_the_model_and_program_then_points(tmp_path):
    """The acceptance test of the pointing model: ten short `fit` sessions accumulate in one file;
    the fit recovers the simulated terms within their standard errors; `program` on a source no
    session tracked goes from the whole model's error to the floor of the dish's controller."""
    folder = tmp_path / "sessions"
    for i, (target, start) in enumerate(LEARN):
        summary = run_inprocess(session_scenario(target, start, 20), "fit", seed=11 + i, sessions=folder,
                                session_id=f"learn-{i}")
        assert summary["phase"] == "DONE" and summary["mae_deg"] < 0.06, (target, summary["mae_deg"])  # acquisition included
        assert "pointing model pm.json" in summary["pointing_model"]
    pf = load(folder / "pm.json", "xy")
    assert len(pf.samples.sessions) == len(LEARN) and len(pf.samples) > 350
    assert pf.left_out == () and pf.fit.outliers <= 5
    true = PointingModel.from_sim(session_scenario(*UNSEEN, 20).config.sim, "xy").coefficients
    for term, value in true.items():
        fitted, se = pf.fit.coefficients[term], pf.fit.std_errors[term]
        assert se < 0.012, term
        assert abs(fitted - value) < 3 * se, f"{term}: fitted {fitted:+.4f} +- {se:.4f}, simulated {value:+.4f}"
    without = run_inprocess(session_scenario(*UNSEEN, 20, pointing_model=None), "program", seed=3)
    with_model = run_inprocess(session_scenario(*UNSEEN, 20), "program", seed=3, sessions=folder)
    assert without["mae_deg"] == pytest.approx(0.47, abs=0.05)
    assert with_model["mae_deg"] <= 0.02 and with_model["max_deg"] < 0.03
    # program is open loop: it took nothing, and the file is as the fit sessions left it.
    assert "no samples from this session (program is open loop)" in with_model["pointing_model"]
    assert len(load(folder / "pm.json", "xy").samples) == len(pf.samples)


@pytest.mark.slow
def test_an_azel_mount_learns_its_own_terms(tmp_path):
    folder = tmp_path / "sessions"
    for i, (target, start) in enumerate(LEARN[:4]):
        # 45 min: an azimuth slew from the stow (El 90) at the simulated servo's 0.1 deg/s takes up to 30.
        run_inprocess(session_scenario(target, start, 45, geometry="azel"), "fit", seed=i, sessions=folder)
    pf = load(folder / "pm.json", "azel")
    assert pf.fit is not None and set(pf.fit.terms) | set(pf.left_out) == set(TERMS["azel"])
    assert {"IA", "IE"} <= set(pf.fit.terms)
    with pytest.raises(PointingFileError, match="the pointing model is of a 'azel' mount, and this one is 'xy'"):
        load(folder / "pm.json", "xy")


def test_a_missing_file_is_a_fresh_model_and_a_damaged_one_one_clear_line(tmp_path):
    sc = session_scenario(*UNSEEN, 20)
    fresh = PointingLearner.for_scenario(sc, tmp_path, "fit")
    assert fresh.model.is_zero and not (tmp_path / "pm.json").exists()
    (tmp_path / "pm.json").write_text("{not json")
    with pytest.raises(PointingFileError) as exc:
        run_inprocess(sc, "program", sessions=tmp_path)
    assert str(exc.value).startswith(f"{tmp_path / 'pm.json'}: not a pointing-model file") and "\n" not in str(exc.value)
    (tmp_path / "pm.json").write_text(json.dumps({"format": "beamlock.pointing-model", "version": 1,
                                                  "geometry": "xy", "samples": {"geometry": "xy"}}))
    with pytest.raises(PointingFileError, match="a damaged pointing-model file: samples' axis1_deg must be a list"):
        load(tmp_path / "pm.json", "xy")
    assert (tmp_path / "pm.json").read_text().startswith('{"format"')  # refused, and left as it was


@pytest.mark.slow
def test_the_agent_aims_through_the_file_and_refuses_a_damaged_one(memory, tmp_path):
    """On the bus: the agent service reads [agent] pointing_model from its sessions folder, its
    program track is corrected by it, a fit session adds to it; a damaged file refuses the start."""
    from beamlock.client import run_track

    folder = tmp_path / "sessions"
    # A model learned in process (a sky's worth of samples), then used by the agent on the bus.
    model = PointingModel("xy", PointingModel.from_sim(load_scenario(SCENARIO).config.sim, "xy").coefficients)
    s = PointingSamples("xy")
    rng = np.random.default_rng(8)
    for k in range(8):
        for a1, a2 in zip(*sky_axes("xy", rng, 10)):
            s.add(a1, a2, *model.offsets(a1, a2), session=f"s{k}")
    from agent_svc.pointing import PointingFile, save

    save(PointingFile(folder / "pm.json", s, fit=fit_samples(s)))
    memory.service("sim", "--speed", "0")
    for name in ("mount", "sdr", "ephemeris"):
        memory.service(name)
    memory.service("agent", "--sessions", str(folder))
    sc = load_scenario(scenario_file(tmp_path, base="pointing-model.toml",
                                     scenario={"start": "2025-08-22T00:30:00+07:00", "end": "2025-08-22T00:45:00+07:00"},
                                     agent={"pointing_model": "pm.json"}))
    prog = run_track(memory.transport(), sc, "program", 3, show_status=False)
    assert prog["phase"] == "DONE" and prog["mae_deg"] < 0.02, prog["mae_deg"]
    assert "program is open loop" in prog["pointing_model"]
    fit = run_track(memory.transport(), sc, "fit", 3, show_status=False)
    assert fit["phase"] == "DONE" and len(load(folder / "pm.json", "xy").samples) > len(s)
    assert "from this session" in fit["pointing_model"]
    (folder / "pm.json").write_text("[]")
    bus = memory.bus("pointing-test")
    r = bus.request(Keys(SITE).cmd("agent", "start"), AgentStart(scenario=sc.to_dict(), policy="fit"))
    assert isinstance(r, Reply) and not r.accepted and "pm.json: not a pointing-model file" in r.reason
    assert (folder / "pm.json").read_text() == "[]"
    bus.close()


def test_beamlock_pointing_shows_the_fit_and_draws_it(tmp_path, capsys):
    from agent_svc.pointing import PointingFile, save
    from beamlock.cli import build_parser

    def beamlock(*argv):  # the verb as main() runs it, without main()'s signal handlers
        args = build_parser().parse_args(["pointing", *argv])
        return args.fn(args)

    s = synthetic("xy", seed=9, sessions=10, per_session=20)
    save(PointingFile(tmp_path / "pm.json", s, fit=fit_samples(s)))
    assert beamlock(str(tmp_path / "pm.json"), "--plot", str(tmp_path / "pm.png")) == 0
    out = capsys.readouterr().out
    assert "pointing model pm.json: 200 samples from 10 session(s)" in out
    assert "TF" in out and "gravity droop" in out
    assert (tmp_path / "pm.png").stat().st_size > 10_000
    assert beamlock(str(tmp_path / "pm.json"), "--json") == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["samples"] == 200 and set(shown["fit"]["coefficients"]) == set(TERMS["xy"])
    # A ConfigError: main() prints it as one line, "beamlock pointing: <this>", and returns 2.
    with pytest.raises(ConfigError, match=r"missing.json: no such pointing-model file$"):
        beamlock(str(tmp_path / "missing.json"))
