"""The bracelet geometry convention of README "Geometry", pinned to numbers."""

import math

import numpy as np
import pytest

from movitd.vision.geometry import Pose, bracelet_model, face_width, in_reference_frame, single_model


def test_face_width_of_a_five_sided_wrist_bracelet():
    assert face_width(32, 5) == pytest.approx(23.25, abs=0.005)  # eq 3.4


def test_black_square_is_three_quarters_of_the_face():
    b = bracelet_model("left_wrist", (1, 2, 3, 4, 5), 32)
    assert b.faces[0].size == pytest.approx(0.75 * 23.2494, abs=1e-3)
    assert b.q_mm == pytest.approx(23.2494 / 8, abs=1e-3)


def test_face_zero_faces_along_x_and_its_corners_follow_the_convention():
    b = bracelet_model("w", (1, 2, 3, 4, 5), 32)
    f = b.faces[0]
    h = f.size / 2
    np.testing.assert_allclose(f.normal, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(f.centre, [16, 0, 0], atol=1e-12)
    # marker +x = z × normal = +y of the bracelet; marker +y = bracelet +z (distal)
    np.testing.assert_allclose(f.corners, [[16, -h, h], [16, h, h], [16, h, -h], [16, -h, -h]], atol=1e-12)


def test_faces_go_round_the_limb_counter_clockwise_at_the_inscribed_radius():
    b = bracelet_model("w", (1, 2, 3, 4, 5), 32, thickness_mm=1.5)
    for k, f in enumerate(b.faces):
        a = 2 * math.pi * k / 5
        np.testing.assert_allclose(f.normal, [math.cos(a), math.sin(a), 0], atol=1e-12)
        assert np.linalg.norm(f.centre) == pytest.approx(17.5)
        assert np.linalg.det(f.rotation) == pytest.approx(1.0)
        # all four corners lie in the face's plane
        np.testing.assert_allclose((f.corners - f.centre) @ f.normal, 0, atol=1e-12)


def test_a_band_net_closes_round_the_polygon_its_faces_lie_on():
    """With a band t thick the faces' outline is the n-gon round D + 2t: edges of neighbouring
    faces meet, and the black square is 0.75 of that wider face."""
    n, d, t = 5, 32.0, 1.5
    b = bracelet_model("w", (1, 2, 3, 4, 5), d, thickness_mm=t)
    w = (d + 2 * t) * math.tan(math.pi / n)
    assert all(f.size == pytest.approx(0.75 * w) for f in b.faces)
    # the right edge of face k (centre + w/2 along its marker x) is the left edge of face k + 1
    for k in range(n):
        f, g = b.faces[k], b.faces[(k + 1) % n]
        right = f.centre + f.rotation[:, 0] * w / 2
        left = g.centre - g.rotation[:, 0] * w / 2
        np.testing.assert_allclose(right, left, atol=1e-9)
    # the same model as a net printed for the band's outer diameter with no thickness
    outer = bracelet_model("w", (1, 2, 3, 4, 5), d + 2 * t)
    for f, g in zip(b.faces, outer.faces):
        np.testing.assert_allclose(f.corners, g.corners, atol=1e-9)


def test_face_size_override():
    b = bracelet_model("a", (1, 2, 3, 4, 5), 37, face_size_mm=20)
    assert all(f.size == 20 for f in b.faces)


def test_flat_marker_corners_in_aruco_order():
    m = single_model("ref", "reference", 0, 60)
    np.testing.assert_allclose(m.faces[0].corners, [[-30, 30, 0], [30, 30, 0], [30, -30, 0], [-30, -30, 0]])


def test_reference_transform_is_eq_3_1_to_3_3():
    a = math.radians(30)
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    ref = Pose(R, np.array([10.0, 20.0, 400.0]))
    p_ref = np.array([50.0, -20.0, 5.0])
    p_cam = ref.apply(p_ref[None])[0]
    np.testing.assert_allclose(in_reference_frame(ref, p_cam), p_ref, atol=1e-9)
