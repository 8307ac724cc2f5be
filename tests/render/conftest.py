from __future__ import annotations

import pytest

from capturekit.io.scenario_file import load_scenario


@pytest.fixture(scope="module")
def scenario():
    """The paper's scenario."""
    return load_scenario(None, [])


@pytest.fixture(scope="module")
def paper_renderer(scenario):
    """A renderer of the paper's scene, released after the module."""
    pytest.importorskip("moderngl")
    from capturekit.render.renderer import Renderer

    r = Renderer(scenario)
    yield r
    r.release()
