from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from pcf_mujoco import features as F


def test_distances() -> None:
    assert F.distance((0, 0, 0), (3, 4, 0)) == 5.0
    assert F.distance((1, 2, 3), (1, 2, 3)) == 0.0
    assert F.distance_xy((0, 0, 5), (3, 4, -7)) == 5.0
    assert F.distance(np.array([0.0, 0, 0]), (0, 0, 2)) == 2.0


def test_height_above_table() -> None:
    assert F.height_above_table({"table_height": 0.4}, (1.0, 0.7, 0.425)) == pytest.approx(0.025)
    assert F.height_above_table({"table_height": 0.4}, (1.0, 0.7, 0.3)) == pytest.approx(-0.1)


def test_quat_angle_of_known_rotations() -> None:
    identity = (1.0, 0.0, 0.0, 0.0)
    z90 = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
    x180 = (0.0, 1.0, 0.0, 0.0)
    assert F.quat_angle(identity, identity) == 0.0
    assert F.quat_angle(identity, z90) == pytest.approx(math.pi / 2)
    assert F.quat_angle(z90, identity) == pytest.approx(math.pi / 2)
    assert F.quat_angle(identity, x180) == pytest.approx(math.pi)
    # q and -q are the same orientation
    assert F.quat_angle(z90, tuple(-c for c in z90)) == pytest.approx(0.0, abs=1e-7)
    # 270 degrees one way is 90 the other way
    z270 = (math.cos(3 * math.pi / 4), 0.0, 0.0, math.sin(3 * math.pi / 4))
    assert F.quat_angle(identity, z270) == pytest.approx(math.pi / 2)
    # inputs need not be unit length
    assert F.quat_angle((2.0, 0, 0, 0), (0, 0, 0, 3.0)) == pytest.approx(math.pi)
    # composition: z90 then z90 is z180
    z180 = (0.0, 0.0, 0.0, 1.0)
    assert F.quat_angle(z90, z180) == pytest.approx(math.pi / 2)


def test_quat_rotate_and_axis_angle() -> None:
    z90 = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
    np.testing.assert_allclose(F.quat_rotate(z90, (1, 0, 0)), (0, 1, 0), atol=1e-12)
    np.testing.assert_allclose(F.quat_rotate(z90, (0, 0, 1)), (0, 0, 1), atol=1e-12)
    x90 = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)
    np.testing.assert_allclose(F.quat_rotate(x90, (0, 1, 0)), (0, 0, 1), atol=1e-12)
    assert F.axis_angle((1, 0, 0), (0, 1, 0)) == pytest.approx(math.pi / 2)
    assert F.axis_angle((1, 0, 0), (-2, 0, 0)) == pytest.approx(math.pi)
    assert F.axis_angle((1, 1, 0), (1, 0, 0)) == pytest.approx(math.pi / 4)
    assert F.axis_angle((0, 0, 0), (1, 0, 0)) == 0.0


def test_quat_rotate_agrees_with_mujoco() -> None:
    import mujoco

    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3)
        out = np.zeros(3)
        mujoco.mju_rotVecQuat(out, v, q)
        np.testing.assert_allclose(F.quat_rotate(q, v), out, atol=1e-12)


def test_gripper_and_hand_opening() -> None:
    assert F.gripper_opening({"gripper_opening": 0.05}) == 0.05
    tips = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1], [0.3, 0.4, 0]], dtype=float)
    state = {"fingertips": tips}
    assert F.hand_opening(state) == pytest.approx((0.1 + 0.1 + 0.1 + 0.5) / 4)
    assert F.fingertip_distance(state, (0, 0, 0)) == pytest.approx((0 + 0.1 + 0.1 + 0.1 + 0.5) / 5)


def test_contacts() -> None:
    state = {
        "contacts": (
            ("index", "object"),
            ("object", "palm"),
            ("left_finger", "table"),
            ("object", "thumb"),
        )
    }
    assert F.in_contact(state, "object", "index")
    assert F.in_contact(state, "index", "object")
    assert not F.in_contact(state, "index", "palm")
    assert F.in_contact(state, "table", "any")
    assert not F.in_contact(state, "floor", "any")
    assert F.touching(state, "object") == ("index", "palm", "thumb")
    assert F.fingers_touching(state, "object") == 2  # the palm is not a finger
    assert F.fingers_touching(state, "table") == 1
    assert F.fingers_touching({"contacts": ()}) == 0


def test_push_point() -> None:
    assert F.push_point((1.0, 0.0, 0.4), (0.0, 0.0, 0.4), 0.05) == pytest.approx((1.05, 0.0, 0.4))
    p = F.push_point((0.0, 0.0, 0.42), (0.3, 0.4, 0.4), 0.1)
    assert p == pytest.approx((-0.06, -0.08, 0.42))
    assert F.push_point((1.0, 1.0, 0.4), (1.0, 1.0, 0.4)) == (1.0, 1.0, 0.4)


@pytest.mark.parametrize(
    "library",
    [F.fetch_library(True), F.fetch_library(False), F.hand_library(), F.adroit_library()],
)
def test_libraries_are_typed_and_documented(library) -> None:
    for entry in library.describe():
        fn = library.functions[entry["name"]]
        sig = inspect.signature(fn)
        assert sig.return_annotation is not inspect.Signature.empty, entry["name"]
        for p in sig.parameters.values():
            assert p.annotation is not inspect.Parameter.empty, (entry["name"], p.name)
        assert len(entry["doc"]) > 40
        assert entry["signature"].startswith(entry["name"] + "(")


def test_reach_library_has_no_object_helpers() -> None:
    names = set(F.fetch_library(False).functions)
    assert "push_point" not in names and "fingers_touching" not in names
    assert {"distance", "gripper_opening"} <= names
