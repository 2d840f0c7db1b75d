"""Shared fixtures: the data folder, the default mouse model, a seeded random generator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import armo


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The project's shared test data (``../shared/data``; these files exist in CI)."""
    return Path(__file__).resolve().parents[2] / "shared" / "data"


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
