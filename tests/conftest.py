"""Shared fixtures: the data folder, the default mouse model, a seeded random generator."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import armo

#: Environment variable naming the folder of real test data (default: ``../shared/data`` beside
#: the repository). Absent data skips the tests that need it, except under ``CI=true``.
DATA_VARIABLE = "ARMO_TEST_DATA"


def shared_data_folder() -> Path:
    """The folder of real test data, from ``$ARMO_TEST_DATA`` or ``../shared/data``."""
    default = Path(__file__).resolve().parents[2] / "shared" / "data"
    return Path(os.environ.get(DATA_VARIABLE, default))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The project's real test data; skips (fails under ``CI=true``) when it is absent."""
    folder = shared_data_folder()
    if not folder.is_dir():
        message = f"real test data not found at {folder} (set {DATA_VARIABLE} to its folder)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message + "; under CI=true missing data is a failure")
        pytest.skip(message)
    return folder


@pytest.fixture(scope="session")
def simple_skin_path(shared_data: Path) -> Path:
    """glTF's SimpleSkin sample: 10 vertices, 2 joints."""
    return shared_data / "gltf" / "SimpleSkin.gltf"


@pytest.fixture(scope="session")
def model() -> armo.BodyModel:
    """The default mouse, loaded once."""
    return armo.BodyModel.load()


@pytest.fixture
def rng() -> np.random.Generator:
    """A freshly seeded generator per test, so every test is reproducible on its own."""
    return np.random.default_rng(20240611)
