"""Camera models: lens distortion as librealsense and OpenCV define it, and a registered cloud
of a distorted colour camera against the surface it sees."""

import cv2
import numpy as np
import pytest

from apple_cli.camera import (CameraError, Extrinsic, Intrinsics, backproject, quaternion_to_rotation,
                              register_depth_to_color)

# a D455-like colour lens (k1 k2 p1 p2 k3); a D435's colour coefficients are all zero
COEFFS = (-0.055, 0.065, -0.0006, 0.0007, -0.02)
MODELS = ("plumb_bob", "Brown Conrady", "Modified Brown Conrady", "Inverse Brown Conrady")


def scattered_points(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.45, 0.45, n), rng.uniform(-0.3, 0.3, n), rng.uniform(0.5, 1.2, n)])


@pytest.mark.parametrize("model", MODELS)
def test_rays_invert_project_for_every_brown_model(model):
    intr = Intrinsics(1280, 720, 640.0, 641.0, 636.0, 362.0, model, COEFFS)
    pts = scattered_points()
    uv = intr.project(pts)
    assert np.allclose(intr.rays(uv[:, 0], uv[:, 1]) * pts[:, 2:3], pts, rtol=0, atol=1e-12)
    # the lens moves points at the image's edge by pixels, so a pinhole model would be off
    assert np.abs(uv - Intrinsics(1280, 720, 640.0, 641.0, 636.0, 362.0).project(pts)).max() > 5


def test_distortion_matches_opencv_and_librealsense():
    pts = scattered_points()
    plumb = Intrinsics(1280, 720, 640.0, 641.0, 636.0, 362.0, "plumb_bob", COEFFS)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), plumb.K, np.array(COEFFS))
    assert np.allclose(plumb.project(pts), ref[:, 0], rtol=0, atol=1e-9)
    undistorted = cv2.undistortPoints(ref, plumb.K, np.array(COEFFS),
                                      criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
    assert np.allclose(plumb.rays(ref[:, 0, 0], ref[:, 0, 1])[:, :2], undistorted[:, 0], rtol=0, atol=1e-10)
    # librealsense's rs2_deproject_pixel_to_point for an inverse model: the polynomial, once
    inverse = Intrinsics(1280, 720, 640.0, 641.0, 636.0, 362.0, "Inverse Brown Conrady", COEFFS)
    k1, k2, p1, p2, k3 = COEFFS
    u, v = np.meshgrid(np.arange(0, 1280, 37.0), np.arange(0, 720, 29.0))
    x, y = (u.ravel() - 636.0) / 640.0, (v.ravel() - 362.0) / 641.0
    r2 = x * x + y * y
    f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
    want = np.column_stack([x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                            y * f + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)])
    assert np.allclose(inverse.rays(u.ravel(), v.ravel())[:, :2], want, rtol=0, atol=1e-15)
    # and its rs2_project_point_to_pixel for a modified model: the radial scale first, then the
    # tangential terms of the scaled point (with the unscaled r^2)
    modified = Intrinsics(1280, 720, 640.0, 641.0, 636.0, 362.0, "Modified Brown Conrady", COEFFS)
    x, y = pts[:, 0] / pts[:, 2], pts[:, 1] / pts[:, 2]
    r2 = x * x + y * y
    f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
    x, y = x * f, y * f
    want = np.column_stack([640.0 * (x + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)) + 636.0,
                            641.0 * (y + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)) + 362.0])
    assert np.allclose(modified.project(pts), want, rtol=0, atol=1e-9)
    # Brown Conrady is plumb_bob by librealsense's name
    brown = Intrinsics(1280, 720, 640.0, 641.0, 636.0, 362.0, "Brown Conrady", COEFFS)
    assert np.array_equal(brown.project(pts), plumb.project(pts))


@pytest.mark.parametrize("model", ["plumb_bob", "Inverse Brown Conrady"])
def test_registered_cloud_of_a_distorted_colour_camera_lies_on_the_surface(model):
    # a pinhole depth camera sees a plane tilted 17 degrees about y; the colour camera beside
    # it has a distorting lens. The colour pixels' points must lie on the plane wherever depth
    # reached them (what a picked apple's cloud is made of)
    depth_intr = Intrinsics(640, 480, 390.43, 390.43, 331.39, 242.19, "Brown Conrady")
    color_intr = Intrinsics(640, 480, 380.0, 380.5, 318.0, 243.0, model, COEFFS)
    to_color = Extrinsic(quaternion_to_rotation([0.0, 0.0065, 0.0052, 1.0]), np.array([0.0591, 0.0006, 0.0006]))
    normal = np.array([np.sin(0.3), 0.0, -np.cos(0.3)])
    offset = -0.8 * np.cos(0.3)   # normal . p = offset in the depth camera
    v, u = np.mgrid[0:480, 0:640]
    rays = depth_intr.rays(u.ravel().astype(float), v.ravel().astype(float))
    depth = (offset / (rays @ normal)).reshape(480, 640)
    registered = register_depth_to_color(depth.astype(np.float32), depth_intr, color_intr, to_color)
    pts, _ = backproject(registered, color_intr)
    in_depth = to_color.inverse().apply(pts)
    off_plane = np.abs(in_depth @ normal - offset)
    # within the splat's rounding to whole colour pixels (0.3 mm median)
    assert len(pts) > 0.5 * 640 * 480 and off_plane.max() < 1.0e-3, off_plane.max()
    # read through a pinhole model, as 0.2.3 read every colour pixel, the same pixels miss it
    # by three times that
    pinhole = Intrinsics(640, 480, 380.0, 380.5, 318.0, 243.0)
    wrong, _ = backproject(registered, pinhole)
    assert np.percentile(np.abs(to_color.inverse().apply(wrong) @ normal - offset), 99) > 2.0e-3


def test_unsupported_distortion_is_refused():
    pts = scattered_points(10)
    for intr, message in ((Intrinsics(640, 480, 380, 380, 320, 240, "rational_polynomial", (0.1,) + (0.0,) * 7),
                           "'rational_polynomial' with coefficients"),
                          (Intrinsics(640, 480, 380, 380, 320, 240, "equidistant", (0.1, 0.0, 0.0, 0.0)),
                           "only the Brown-Conrady family"),
                          (Intrinsics(640, 480, 380, 380, 320, 240, "plumb_bob", (float("nan"), 0.0, 0.0, 0.0, 0.0)),
                           "not all finite")):
        assert message in intr.distortion_problem()
        with pytest.raises(CameraError, match=message):
            intr.project(pts)
        with pytest.raises(CameraError, match=message):
            intr.rays(np.array([1.0]), np.array([2.0]))
    # any model without coefficients is a pinhole (what a D435 reports)
    zero = Intrinsics(640, 480, 380, 380, 320, 240, "rational_polynomial", (0.0,) * 8)
    assert zero.distortion_problem() is None and np.allclose(zero.rays(*zero.project(pts).T) * pts[:, 2:3], pts)
