"""Head and eye channels as rotations: Live Link's convention, checked on the real take."""

from __future__ import annotations

import numpy as np
import pytest

from blendrig.animation.rotations import angles_from_matrices, group_of, motion_groups, rotation_matrices
from blendrig.errors import BlendrigError


def test_signs_yaw_right_pitch_down_roll_left_side_down():
    R = rotation_matrices([0.3, 0, 0], [0, 0.3, 0], [0, 0, 0.3])
    fwd = R @ [0, 0, 1.0]
    assert fwd[0, 0] < -0.29  # yaw > 0: the gaze turns to the subject's right (-x)
    assert fwd[1, 1] < -0.29  # pitch > 0: down
    assert (R[2] @ [1.0, 0, 0])[1] < -0.29  # roll > 0: the subject's left side (+x) goes down


def test_angles_round_trip_and_bad_input():
    rng = np.random.default_rng(0)
    y, p, r = rng.uniform(-1, 1, (3, 50))
    back = angles_from_matrices(rotation_matrices(y, p, r))
    np.testing.assert_allclose(np.stack(back), np.stack([y, p, r]), atol=1e-12)
    with pytest.raises(BlendrigError, match="one length"):
        rotation_matrices([0.0], [0.0, 1.0], [0.0])
    assert group_of("RightEyePitch") == "RightEye" and group_of("HeadX") == "Head" and group_of("JawOpen") is None


def test_groups_fill_missing_angles_and_nan(livelink_csv):
    import blendrig

    take = blendrig.load_weights(livelink_csv)
    g = motion_groups(take.channels)
    assert set(g) == {"Head", "LeftEye", "RightEye"} and g["Head"]["translation"] is None
    yaw, pitch, roll = angles_from_matrices(g["LeftEye"]["rotation"])
    np.testing.assert_allclose(yaw, take.channels["LeftEyeYaw"], atol=1e-9)
    # the take's convention: yaw follows eyeLookIn - eyeLookOut of the left eye (radians)
    w = take.select(["eyeLookOutLeft", "eyeLookInLeft"]).weights
    assert np.corrcoef(yaw, w[:, 1] - w[:, 0])[0, 1] > 0.99
    h = motion_groups({"HeadYaw": np.array([0.0, np.nan, 0.2]), "HeadX": np.array([1.0, 2.0, 3.0])})["Head"]
    np.testing.assert_allclose(angles_from_matrices(h["rotation"])[0], [0.0, 0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(h["translation"][:, 0], [1, 2, 3])
