"""The ergodic core against hand-computed cases (docs/design.md, the ergodic metric)."""
import numpy as np
import pytest

from ergoframe.basis import Basis


def test_lambda_and_h_for_small_K():
    b = Basis(3, (2.0, 1.0))
    # Λ_k = (1 + kx² + ky²)^(-3/2)
    assert b.lam[0, 0] == pytest.approx(1.0)
    assert b.lam[1, 0] == pytest.approx(2 ** -1.5)
    assert b.lam[1, 1] == pytest.approx(3 ** -1.5)
    assert b.lam[2, 1] == pytest.approx(6 ** -1.5)
    # h_k = sqrt(Lx·Ly·(½ if kx>0)(½ if ky>0)) with Lx = 2, Ly = 1
    assert b.h[0, 0] == pytest.approx(np.sqrt(2.0))
    assert b.h[1, 0] == pytest.approx(np.sqrt(1.0))
    assert b.h[0, 2] == pytest.approx(np.sqrt(1.0))
    assert b.h[2, 2] == pytest.approx(np.sqrt(0.5))


def test_basis_is_orthonormal_on_the_canvas():
    L = (0.3, 0.2)
    b = Basis(5, L)
    n = 400  # midpoint rule is exact for these cosines on a fine grid up to tiny error
    xs = (np.arange(n) + 0.5) / n * L[0]
    ys = (np.arange(n) + 0.5) / n * L[1]
    X, Y = np.meshgrid(xs, ys)
    F = b.F(np.stack([X.ravel(), Y.ravel()], 1)).reshape(-1, 25)
    gram = F.T @ F * (L[0] / n) * (L[1] / n)
    assert np.allclose(gram, np.eye(25), atol=1e-9)


def test_uniform_target_has_only_the_constant_coefficient():
    b = Basis(8, (0.4, 0.3))
    pk = b.phi_k(np.ones((90, 120)))
    assert pk[0, 0] == pytest.approx(1 / np.sqrt(0.4 * 0.3))  # ∫ φ F_0 = (1/area)·area/h_0
    rest = pk.copy()
    rest[0, 0] = 0
    assert np.abs(rest).max() < 1e-12


def test_dense_sample_of_the_target_gives_near_zero_metric():
    rng = np.random.default_rng(1)
    L = (0.2, 0.25)
    H, W = 100, 80
    yy, xx = np.mgrid[0:H, 0:W]
    dens = np.exp(-((xx - 30) ** 2 + (yy - 60) ** 2) / 200.0) + 0.5 * (xx > 55)
    b = Basis(12, L)
    pk = b.phi_k(dens)
    # points drawn from the pixel density, jittered inside their pixel
    p = (dens / dens.sum()).ravel()
    idx = rng.choice(p.size, size=400_000, p=p)
    r, c = np.divmod(idx, W)
    x = (c + rng.random(idx.size)) / W * L[0]
    y = L[1] - (r + rng.random(idx.size)) / H * L[1]
    eps = b.metric(b.c_k(np.stack([x, y], 1)), pk)
    uniform = b.metric(b.phi_k(np.ones_like(dens)), pk)
    assert eps < 1e-4 * uniform


def test_phi_k_is_a_dct_of_the_image():
    """φ_k from the two matrix products equals the explicit sum over pixels."""
    rng = np.random.default_rng(0)
    d = rng.random((6, 5))
    L = (0.5, 0.6)
    b = Basis(4, L)
    H, W = d.shape
    expect = np.zeros((4, 4))
    for i in range(H):
        for j in range(W):
            x, y = (j + 0.5) / W * L[0], L[1] - (i + 0.5) / H * L[1]
            expect += d[i, j] * b.F(np.array([[x, y]]))[0]
    expect /= d.sum()
    assert np.allclose(b.phi_k(d), expect)


def test_gradient_matches_finite_differences():
    b = Basis(6, (0.3, 0.2))
    p = np.array([0.11, 0.07])
    g = b.grad_F(p)
    h = 1e-6
    for a in range(2):
        dp = np.zeros(2)
        dp[a] = h
        fd = (b.F((p + dp)[None])[0] - b.F((p - dp)[None])[0]) / (2 * h)
        assert np.allclose(g[a], fd, atol=1e-5)


def test_running_metric_matches_direct_computation():
    rng = np.random.default_rng(2)
    b = Basis(7, (1.0, 1.0))
    xy = rng.random((500, 2))
    pk = b.phi_k(rng.random((20, 20)))
    at = np.array([0, 9, 99, 250, 499])
    run = b.running_metric(xy, pk, at)
    direct = [b.metric(b.c_k(xy[: i + 1]), pk) for i in at]
    assert np.allclose(run, direct)


def test_reconstruction_of_phi_k_resembles_the_target():
    L = (1.0, 1.0)
    H = W = 64
    yy, xx = np.mgrid[0:H, 0:W]
    dens = ((xx - 20) ** 2 + (yy - 40) ** 2 < 100).astype(float)
    b = Basis(20, L)
    rec = b.reconstruct(b.phi_k(dens), W, H)
    assert np.corrcoef(rec.ravel(), dens.ravel())[0, 1] > 0.9


def test_empty_density_is_an_error_not_nan():
    with pytest.raises(ValueError, match="empty"):
        Basis(4, (1, 1)).phi_k(np.zeros((10, 10)))
