import numpy as np
import pytest

from mnbv_opt import paper_camera


@pytest.fixture
def cam():
    return paper_camera()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_spd(rng, scale=1e-4, cond=10.0):
    """A random SPD 3x3 matrix with eigenvalues in [scale, scale*cond]."""
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    ev = scale * np.exp(rng.uniform(0, np.log(cond), 3))
    return Q @ np.diag(ev) @ Q.T


def random_rotation(rng):
    Q, Rm = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q @ np.diag(np.sign(np.diag(Rm)))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q
