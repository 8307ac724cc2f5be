"""Campaign records: parsing, reproducible draws, overrides, statistics, ground-truth figures
(the event columns: tests/core/mission/test_events.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomllib
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capturekit.core.camera.pinhole import PinholeCamera
from capturekit.core.campaign.columns import flatten_values, value_columns
from capturekit.core.campaign.dispersion import Distribution, parse_dispersion
from capturekit.core.campaign.ground_truth import first_within
from capturekit.core.campaign.plan import check_against, plan_run, toml_value
from capturekit.core.campaign.spec import campaign_from_dict
from capturekit.core.campaign.statistics import (
    clopper_pearson_interval,
    rss_slope_mb_per_run,
    wilson_interval,
)
from capturekit.errors import ScenarioError
from tests.conftest import REPO

CAMPAIGN = REPO / "pipelines" / "paper2010-campaign.toml"


@pytest.fixture(scope="module")
def spec():
    return campaign_from_dict(tomllib.loads(CAMPAIGN.read_text()))


@pytest.fixture(scope="module")
def base(paper):
    return paper.to_dict()


def small(*dispersions, **meta):
    return campaign_from_dict(
        {
            "campaign": {"name": "t", "scenario": "x.toml", "seed": 3, **meta},
            "dispersions": list(dispersions),
        }
    )


def test_the_paper_campaign_parses_and_fits_the_paper_scenario(spec, base):
    assert spec.meta.scenario == "paper2010.toml"
    names = [d.name for d in spec.dispersions]
    assert len(names) == len(set(names)) >= 10
    check_against(spec, base)
    kinds = {d.distribution for d in spec.dispersions}
    assert kinds == set(Distribution)
    assert {d.name for d in spec.dispersions if d.drift} == {
        "focal_drift",
        "baseline_drift",
        "right_camera_drift",
    }


def test_a_run_depends_only_on_the_seed_and_its_index(spec, base):
    a = [plan_run(spec, base, i) for i in range(5)]
    b = [plan_run(spec, base, i) for i in reversed(range(5))][::-1]
    assert a == b
    assert len({p.seed for p in a}) == 5
    assert len({p.values for p in a}) == 5
    other = campaign_from_dict(
        {**_plain(spec), "campaign": {**_plain(spec)["campaign"], "seed": 4}}
    )
    assert plan_run(other, base, 0).values != a[0].values


def _plain(spec):
    from capturekit.core.campaign.spec import campaign_to_plain

    return campaign_to_plain(spec)


def test_adding_a_dispersion_leaves_the_others_draws_unchanged(base):
    d1 = {"name": "pos", "key": "chaser.initial.position", "distribution": "normal", "sigma": 0.1}
    d1["sigma"] = [0.1, 0.1, 0.1]
    d2 = {"name": "mass", "key": "target.mass", "distribution": "uniform", "low": 0, "high": 9}
    one, two = small(d1), small(d2, d1)
    for i in range(5):
        assert (
            dict(plan_run(two, base, i).values)["pos"] == dict(plan_run(one, base, i).values)["pos"]
        )


def test_the_plain_form_parses_back_to_the_same_spec(spec):
    assert campaign_from_dict(_plain(spec)) == spec
    assert campaign_from_dict(_plain(spec)).digest() == spec.digest()


def test_overrides_carry_the_exact_values(spec, base):
    for i in range(20):
        plan = plan_run(spec, base, i)
        parsed = {}
        for text in plan.world_overrides:
            key, _, raw = text.partition("=")
            parsed[key] = tomllib.loads(f"v = {raw}")["v"]
        values = dict(plan.values)
        offset = np.asarray(values["chaser_position"])
        assert parsed["chaser.initial.position"] == list(
            np.asarray(base["chaser"]["initial"]["position"]) + offset
        )
        assert parsed["target.mode"] == values["target_mode"]
        assert parsed["noise.variance"] == values["noise_variance"]
        assert parsed["scenario.seed"] == plan.seed
        assert not any(o.startswith("cameras.") for o in plan.overrides)
        assert {o.split("=")[0] for o in plan.drift_overrides} == {
            "cameras.fov_deg",
            "cameras.base_left.position",
            "cameras.base_right.position",
            "cameras.base_right.attitude_deg",
        }


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_toml_literals_round_trip_floats_exactly(x):
    assert tomllib.loads(f"v = {toml_value(x)}")["v"] == x
    assert tomllib.loads(f"v = {toml_value([x, -x])}")["v"] == [x, -x]


def test_toml_literals_of_words_flags_and_integers():
    for v in ("spin", 'a "quoted" word', True, False, 7, -3):
        assert tomllib.loads(f"v = {toml_value(v)}")["v"] == v


def test_truncated_normal_draws_stay_inside_and_keep_their_spread():
    d = parse_dispersion(
        {
            "key": "k",
            "distribution": "normal",
            "mean": [1.0, -2.0],
            "sigma": [0.5, 2.0],
            "truncate": 2.0,
        },
        "d",
    )
    rng = np.random.default_rng(0)
    x = np.array([d.draw(rng) for _ in range(4000)])
    z = (x - np.array([1.0, -2.0])) / np.array([0.5, 2.0])
    assert np.abs(z).max() <= 2.0
    assert np.allclose(z.mean(axis=0), 0.0, atol=0.05)
    # Standard deviation of a normal truncated at ±2σ: 0.880σ.
    assert np.allclose(z.std(axis=0), 0.880, atol=0.03)


def test_uniform_and_choice_draws():
    u = parse_dispersion({"key": "k", "distribution": "uniform", "low": 2.0, "high": 3.0}, "d")
    c = parse_dispersion(
        {"key": "k", "distribution": "choice", "values": ["a", "b"], "weights": [3, 1]}, "d"
    )
    rng = np.random.default_rng(1)
    x = np.array([u.draw(rng) for _ in range(2000)])
    assert x.min() >= 2.0 and x.max() <= 3.0 and abs(x.mean() - 2.5) < 0.03
    picks = [c.draw(rng) for _ in range(4000)]
    assert set(picks) == {"a", "b"}
    assert abs(picks.count("a") / 4000 - 0.75) < 0.03


def test_focal_and_baseline_scales_perturb_the_true_cameras_as_named(paper, base):
    spec = small(
        {
            "name": "f",
            "derived": "focal_scale",
            "distribution": "uniform",
            "low": 1.01,
            "high": 1.01,
        },
        {
            "name": "b",
            "derived": "baseline_scale",
            "distribution": "uniform",
            "low": 0.99,
            "high": 0.99,
        },
    )
    plan = plan_run(spec, base, 0)
    assert plan.overrides[-1].startswith("scenario.seed=")
    sets = dict(
        (k, tomllib.loads(f"v = {v}")["v"])
        for k, _, v in (o.partition("=") for o in plan.drift_overrides)
    )
    cam = PinholeCamera(512, 512, sets["cameras.fov_deg"])
    nominal = PinholeCamera.from_config(paper.cameras)
    assert cam.focal_px == pytest.approx(1.01 * nominal.focal_px, rel=1e-12)
    left = np.array(sets["cameras.base_left.position"])
    right = np.array(sets["cameras.base_right.position"])
    assert np.linalg.norm(right - left) == pytest.approx(0.99 * 0.36, rel=1e-12)
    assert np.allclose(left + right, 0.0)


@pytest.mark.parametrize(
    ("table", "fragment"),
    [
        (
            {"key": "a", "derived": "focal_scale", "distribution": "normal", "sigma": 1},
            "exactly one",
        ),
        ({"key": "a", "distribution": "gauss", "sigma": 1}, "distribution: expected one of"),
        ({"key": "a", "distribution": "normal"}, "sigma: missing required key"),
        ({"key": "a", "distribution": "normal", "sigma": -1}, "sigma: expected values >= 0"),
        ({"key": "a", "distribution": "normal", "sigma": [1, 2], "mean": [0, 0, 0]}, "mean"),
        ({"key": "a", "distribution": "uniform", "low": 2, "high": 1}, "high: expected values >="),
        ({"key": "a", "distribution": "uniform", "low": [1, 2], "high": 3}, "shape of 'low'"),
        ({"key": "a", "distribution": "choice", "values": []}, "values: expected a non-empty"),
        ({"key": "a", "distribution": "choice", "values": [1, 2], "weights": [1]}, "weights"),
        (
            {"key": "a", "distribution": "choice", "values": [1], "sigma": 1},
            "sigma: not a parameter",
        ),
        ({"key": "a", "distribution": "normal", "sigma": 1, "colour": 1}, "colour: unknown key"),
        ({"derived": "zoom", "distribution": "normal", "sigma": 1}, "derived: expected one of"),
        (
            {"derived": "focal_scale", "distribution": "normal", "sigma": 1, "apply": "offset"},
            "scale",
        ),
        ({"key": "a", "distribution": "normal", "sigma": 1, "truncate": 0.1}, "truncate"),
    ],
)
def test_bad_dispersions_are_one_clear_error(table, fragment):
    with pytest.raises(ScenarioError, match="dispersions\\[2\\]") as err:
        parse_dispersion(table, "dispersions[2]")
    assert fragment in str(err.value)


def test_a_key_dispersed_twice_or_a_name_used_twice_is_an_error():
    d = {"key": "target.mass", "distribution": "normal", "sigma": 1.0}
    with pytest.raises(ScenarioError, match="already dispersed"):
        small(d, {**d, "name": "other"})
    with pytest.raises(ScenarioError, match="'target_mass' is already the name"):
        small(d, {**d, "key": "noise.mean", "name": "target_mass"})
    f = {"derived": "focal_scale", "distribution": "normal", "sigma": 0.001}
    with pytest.raises(ScenarioError, match=r"cameras.fov_deg is already dispersed"):
        small(f, {"key": "cameras.fov_deg", "distribution": "normal", "sigma": 0.1})


def test_dispersions_must_fit_the_base_scenario(base):
    bad = [
        ({"key": "target.colour", "distribution": "normal", "sigma": 1.0}, "no such key"),
        ({"key": "target.mode", "distribution": "normal", "sigma": 1.0}, "needs a numeric value"),
        ({"key": "target.initial", "distribution": "normal", "sigma": 1.0}, "is a table"),
        (
            {"key": "chaser.initial.position", "distribution": "normal", "sigma": [1.0, 2.0]},
            "expected 3 elements",
        ),
        ({"key": "target.mass", "distribution": "normal", "sigma": [1.0, 2.0]}, "scalar draw"),
    ]
    for table, fragment in bad:
        with pytest.raises(ScenarioError, match=fragment):
            check_against(small(table), base)


def test_sampled_values_flatten_to_named_columns(spec, base):
    plan = plan_run(spec, base, 3)
    flat = flatten_values(spec, plan)
    assert list(flat) == [c for c, _, _ in value_columns(spec)]
    assert flat["param.chaser_position.y"] == dict(plan.values)["chaser_position"][1]
    assert flat["param.target_mode"] in ("three_axis", "spin")


def test_wilson_and_clopper_pearson_against_published_values():
    w = wilson_interval(8, 10)
    assert (w.low, w.high) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    cp = clopper_pearson_interval(8, 10)
    assert (cp.low, cp.high) == pytest.approx((0.4439, 0.9748), abs=1e-4)
    assert wilson_interval(0, 20).low == 0.0 and clopper_pearson_interval(20, 20).high == 1.0
    assert wilson_interval(0, 0).trials == 0


def test_intervals_cover_their_confidence_by_simulation():
    rng = np.random.default_rng(5)
    for p, n in ((0.9, 40), (0.5, 25), (0.97, 100)):
        k = rng.binomial(n, p, size=3000)
        cover_w = np.mean([(lambda r: r.low <= p <= r.high)(wilson_interval(int(x), n)) for x in k])
        cover_cp = np.mean(
            [(lambda r: r.low <= p <= r.high)(clopper_pearson_interval(int(x), n)) for x in k]
        )
        assert cover_cp >= 0.94  # exact: never below the nominal level (up to sampling)
        assert cover_w >= 0.90


def test_first_within_finds_the_first_instant_inside_both_thresholds():
    t = np.linspace(0.0, 10.0, 101)
    pos = np.column_stack(
        [1.6 + np.maximum(0.0, 1.0 - 0.2 * t), np.zeros_like(t), np.zeros_like(t)]
    )
    angle = np.maximum(0.0, 10.0 - 2.0 * t)  # deg about z
    q = Rotation.from_euler("z", angle[:, None], degrees=True).as_quat(scalar_first=True)
    reached, dmin, amin = first_within(t, pos, q, [1.6, 0, 0], [1, 0, 0, 0], 0.05, 3.0)
    # position inside from t = 4.75, attitude from t = 3.5: first sample at or after 4.75
    assert reached == pytest.approx(4.8)
    assert dmin == pytest.approx(0.0) and amin == pytest.approx(0.0)
    never, dmin, _ = first_within(
        t, pos + np.array([1.0, 0.0, 0.0]), q, [1.6, 0, 0], [1, 0, 0, 0], 0.05, 3.0
    )
    assert never is None and dmin == pytest.approx(1.0)


def test_rss_slope():
    assert rss_slope_mb_per_run([1, 2, 3, 4], [100, 102, 104, 106]) == pytest.approx(2.0)
    assert math.isnan(rss_slope_mb_per_run([1], [100]))


def test_the_ideal_measurement_campaign_is_the_paper_campaign_without_cameras():
    """pipelines/paper2010-campaign-ideal.toml: the same dispersions, ideal sensing."""
    ideal_path = REPO / "pipelines" / "paper2010-campaign-ideal.toml"
    paper = campaign_from_dict(tomllib.loads(CAMPAIGN.read_text()))
    ideal = campaign_from_dict(tomllib.loads(ideal_path.read_text()))
    assert ideal.mission.sensing == "truth" and paper.mission.sensing == "vision"
    assert ideal.dispersions == paper.dispersions


@pytest.mark.parametrize(
    ("name", "mode", "changed", "dropped"),
    [
        ("spin-campaign", "spin", {"target_spin_rate"}, {"target_mode"}),
        ("tumbling-campaign", "tumbling", {"target_rate"}, {"target_mode", "target_spin_rate"}),
    ],
)
def test_the_spin_and_tumbling_campaigns_are_the_paper_campaign_with_a_moving_target(
    name, mode, changed, dropped
):
    """pipelines/spin-campaign.toml and tumbling-campaign.toml: the paper campaign's
    dispersions but the target's mode (fixed) and its rates."""
    paper = campaign_from_dict(tomllib.loads(CAMPAIGN.read_text()))
    other = campaign_from_dict(tomllib.loads((REPO / "pipelines" / f"{name}.toml").read_text()))
    assert f'target.mode="{mode}"' in other.meta.overrides
    assert other.mission == paper.mission
    kept = {d.name: d for d in other.dispersions}
    assert not dropped & kept.keys()
    for d in paper.dispersions:
        if d.name not in changed | dropped:
            assert kept[d.name] == d, d.name
    assert all(kept[c] != d for d in paper.dispersions for c in changed if d.name == c)
