"""The realization's instance record: validation, the start check (also while restoring a margin), the
reference evaluation, and the travel clip of a pose."""

import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.geometry import exp_so3, fov_slack_min, log_so3, look_at_rotation, rotation_angle
from mnbv_opt.model.camera import paper_camera
from mnbv_opt.realize.spec import RealizationSpec, clip_motion, evaluate
from mnbv_opt.sim.scenarios import bundled_scenario


@pytest.fixture(scope="module")
def scn():
    return bundled_scenario("olympic_rings")


def test_clip_motion(scn):
    cam = scn.camera
    X = np.array([[0.0, 0.0, 1.5], [0.3, 0.1, 1.6]])
    spec = RealizationSpec(cam, np.zeros(3), np.eye(3), X, X[0], [0, 0, 1.0], margin=0.01)
    r1 = np.array([0.5, 0.0, 0.2])
    R1 = look_at_rotation(r1, X.mean(axis=0))
    r, R, t = clip_motion(spec, r1, R1, 1 / 30)
    assert 0 < t < 1
    assert np.linalg.norm(r) <= 1 / 30 + 1e-12
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert cam.fov_slacks((X - r) @ R).min() >= 0.01
    r, R, t = clip_motion(spec, np.array([0.01, 0, 0]), R1, 1 / 30)
    assert t == 1.0 and np.array_equal(R, R1)


def test_clip_motion_limits_the_rotation(scn):
    """With max_turn the rotation is cut on the geodesic to exactly the limit (a new matrix; t = 1 when
    the translation is inside its limit), every target kept in view; both limits at once; none binding:
    the pose itself."""
    cam = scn.camera
    X = np.array([[0.0, 0.0, 1.5], [0.3, 0.1, 1.6]])
    spec = RealizationSpec(cam, np.zeros(3), np.eye(3), X, X[0], [0, 0, 1.0], margin=0.01)
    r1 = np.array([0.02, 0.0, 0.01])
    R1 = look_at_rotation(r1, X.mean(axis=0))
    turned = rotation_angle(spec.rotation, R1)
    lim = 0.25 * turned
    r, R, t = clip_motion(spec, r1, R1, 1 / 30, max_turn=lim)
    assert t == 1.0 and np.array_equal(r, r1) and not np.array_equal(R, R1)
    assert abs(rotation_angle(spec.rotation, R) - lim) <= 1e-12
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(R, spec.rotation @ exp_so3(0.25 * log_so3(R1)), atol=1e-14)  # on the geodesic
    assert cam.fov_slacks((X - r) @ R).min() >= 0.01
    far = np.array([0.5, 0.0, 0.2])
    R2 = look_at_rotation(far, X.mean(axis=0))
    lim2 = 0.1 * rotation_angle(spec.rotation, R2)
    r, R, t = clip_motion(spec, far, R2, 1 / 30, max_turn=lim2)
    assert 0 < t < 1 and np.linalg.norm(r) <= 1 / 30 + 1e-12
    assert rotation_angle(spec.rotation, R) <= lim2 + 1e-12 and cam.fov_slacks((X - r) @ R).min() >= 0.01
    r, R, t = clip_motion(spec, r1, R1, 1 / 30, max_turn=2 * turned)  # neither binds: the pose itself
    assert t == 1.0 and np.array_equal(r, r1) and np.array_equal(R, R1)

def test_start_check_and_restoring():
    cam = paper_camera()
    X = np.array([[0.0, 0.0, 1.5], [0.98, 0.0, 1.5]])  # the second ~2 cm inside the edge of the view
    s = fov_slack_min(cam, X)
    assert 0 < s[1] < 0.05
    spec = RealizationSpec(cam, np.zeros(3), np.eye(3), X, X[0], [0, 0, 1.0], margin=0.05)
    with pytest.raises(InputError, match="target 1 .* outside the field of view"):
        spec.check_start()
    RealizationSpec(cam, np.zeros(3), np.eye(3), X, X[0], [0, 0, 1.0], margin=0.05, restoring=True).check_start()
    # restoring: a target to the side of the view may be turned toward, one behind the pair may not
    side = np.array([[0.0, 0.0, 1.5], [2.0, 0.0, 1.5]])
    RealizationSpec(cam, np.zeros(3), np.eye(3), side, side[0], [0, 0, 1.0], restoring=True).check_start()
    behind = np.array([[0.0, 0.0, 1.5], [0.0, 0.0, -1.0]])
    with pytest.raises(InputError, match="target 1"):
        RealizationSpec(cam, np.zeros(3), np.eye(3), behind, behind[0], [0, 0, 1.0], restoring=True).check_start()


@pytest.mark.parametrize("bad, match", [
    ({"view": [0.0, 0.0, -1.0]}, "behind the camera"),
    ({"rho": 0.0}, "rho must be positive"),
    ({"margin": -1.0}, "margin must be >= 0"),
    ({"rotation": 2 * np.eye(3)}, "not a rotation"),
    ({"targets": [[0.0, 0.0]]}, "shape"),
])
def test_bad_specs_are_refused(bad, match):
    kw = dict(camera=paper_camera(), position=np.zeros(3), rotation=np.eye(3), targets=[[0.0, 0.0, 2.0]],
              objective=[0.0, 0.0, 2.0], view=[0.0, 0.0, 1.5])
    kw.update(bad)
    with pytest.raises(InputError, match=match):
        RealizationSpec(**kw)


def test_evaluate_is_psi_plus_the_barrier():
    cam = paper_camera()
    X = np.array([[0.1, 0.0, 2.0], [-0.2, 0.1, 2.5]])
    spec = RealizationSpec(cam, np.zeros(3), np.eye(3), X, X[0], [0.0, 0.0, 1.9], rho=0.01)
    psi, psi_hat, margin = evaluate(spec, spec.position, spec.rotation)
    e = spec.view - X[0]
    assert psi == pytest.approx(e @ e)
    assert psi_hat == pytest.approx(psi + 0.01 / 2 * np.sum(1 / cam.fov_margins(X)))
    assert margin == pytest.approx(fov_slack_min(cam, X).min())
    R_away = look_at_rotation(np.zeros(3), [0.0, 0.0, -1.0])
    assert evaluate(spec, spec.position, R_away)[1] == np.inf  # outside the signed view: no barrier
