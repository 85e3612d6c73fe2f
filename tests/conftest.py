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


@pytest.fixture(scope="session")
def demo_capture(tmp_path_factory):
    """One whole capture of the demo clip's frames 40:50 through the command line (every stage,
    every output file), shared by the end-to-end tests that only read what it wrote."""
    from challencap_blender.cli import main

    out = tmp_path_factory.mktemp("demo")
    assert main(["capture", "--demo", "--out", str(out), "--frames", "40:50", "--quiet"]) == 0
    return out
