"""The dotted-key walker of core.config.records: get_dotted / set_dotted."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capturekit.core.config.records import get_dotted, set_dotted
from capturekit.errors import ScenarioError

names = st.text(alphabet="abcxyz_", min_size=1, max_size=6)


@settings(max_examples=200, deadline=None)
@given(
    path=st.lists(names, min_size=1, max_size=4),
    value=st.one_of(st.integers(), st.floats(allow_nan=False), st.text(max_size=5)),
)
def test_set_then_get_round_trips_and_leaves_siblings(path, value):
    data = {"other": {"kept": 1}}
    key = ".".join(path)
    set_dotted(data, key, value)
    assert get_dotted(data, key) == value
    if path[0] != "other":
        assert data["other"] == {"kept": 1}


@settings(max_examples=100, deadline=None)
@given(n=st.integers(1, 6), index=st.integers(-8, 8), value=st.integers())
def test_list_indices_follow_python_and_missing_entries_fail(n, index, value):
    data = {"arm": {"links": [{"mass": float(i)} for i in range(n)]}}
    key = f"arm.links[{index}].mass"
    if -n <= index < n:
        set_dotted(data, key, value)
        assert get_dotted(data, key) == value == data["arm"]["links"][index]["mass"]
    else:
        with pytest.raises(ScenarioError, match="no entry"):
            set_dotted(data, key, value)
        with pytest.raises(KeyError):
            get_dotted(data, key)


def test_errors_name_the_key():
    data = {"a": {"b": 1}}
    with pytest.raises(KeyError):
        get_dotted(data, "a.c")
    with pytest.raises(ScenarioError, match="a.b: is a value"):
        set_dotted(data, "a.b.c", 2)
    with pytest.raises(ScenarioError, match="bad index"):
        get_dotted(data, "a[x]")
    with pytest.raises(ScenarioError, match="dotted key"):
        set_dotted(data, "a..b", 2)
