import pytest
import tomllib

from capturekit.core.config.scenario import OrbitModel
from capturekit.errors import ScenarioError
from capturekit.io.scenario_file import load_scenario, parse_override, write_scenario


def test_default_is_the_paper(paper):
    assert paper.scenario.name == "paper2010"


def test_overrides_are_toml_typed():
    sc = load_scenario(
        None, ["chaser.initial.position=[-4.0,-0.2,0.25]", "orbit.model=none", "scenario.seed=7"]
    )
    assert sc.chaser.initial.position == (-4.0, -0.2, 0.25)
    assert sc.orbit.model is OrbitModel.NONE
    assert sc.seed == 7


@pytest.mark.parametrize("text", ["novalue", "=3", "a.b=[1,"])
def test_bad_override(text):
    with pytest.raises(ScenarioError):
        parse_override(text)


def test_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[orbit\nmodel = 1")
    with pytest.raises(ScenarioError, match=r"bad\.toml: malformed TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"missing\.toml: scenario file not found"):
        load_scenario(tmp_path / "missing.toml")
    # A bad value given with --set names the option, one in the file names the file.
    with pytest.raises(ScenarioError, match=r"^--set orbit\.model: expected one of"):
        load_scenario(None, ["orbit.model=3"])
    bad.write_text("[scenario]\nname = 3\n")
    with pytest.raises(ScenarioError, match=r"bad\.toml: scenario\.name: expected a string"):
        load_scenario(bad, ["orbit.model='cw'"])


def test_write_read_round_trip(tmp_path, paper):
    path = tmp_path / "resolved.toml"
    write_scenario(path, paper)
    again = load_scenario(path)
    assert again == paper
    assert tomllib.loads(path.read_text())["scenario"]["name"] == "paper2010"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
