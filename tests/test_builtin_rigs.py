"""The built-in rigs of the default mouse: head-fixed (the default) and freely moving."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import armo
from armo.errors import InvalidValueError


def test_freely_moving_rig_is_the_default_mouse_with_wider_trunk_and_head_bounds(model) -> None:
    fixed, free = armo.BodyModel.builtin("head_fixed"), armo.BodyModel.builtin("freely_moving")
    np.testing.assert_array_equal(fixed.rest_vertices, model.rest_vertices)
    np.testing.assert_array_equal(fixed.rotvec_bounds[1], model.rotvec_bounds[1])
    np.testing.assert_array_equal(free.rest_vertices, model.rest_vertices)
    wider = {model.joint_names[j] for j in np.nonzero(np.any(free.rotvec_bounds[1] > model.rotvec_bounds[1], axis=1))[0]}
    assert wider == {"spine_lumbar", "spine_thoracic", "neck", "head", "scapula_l", "scapula_r"}
    assert np.all(free.rotvec_bounds[0] <= model.rotvec_bounds[0]) and np.all(free.rotvec_bounds[1] >= model.rotvec_bounds[1])
    again = pickle.loads(pickle.dumps(free))  # to worker processes as the step that made it
    np.testing.assert_array_equal(again.rotvec_bounds[1], free.rotvec_bounds[1])
    with pytest.raises(InvalidValueError, match=r'no built-in rig "rearing".*freely_moving'):
        armo.BodyModel.builtin("rearing")
