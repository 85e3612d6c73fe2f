import numpy as np
import pytest


@pytest.fixture(scope="session")
def template():
    """The default anny body, built once per test session (anny's first build takes minutes)."""
    from challencap_blender.core.body import anny_template

    return anny_template()


@pytest.fixture(scope="session")
def skeleton(template):
    return template.skeleton


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
