"""The tanh-Gaussian policy scaled to the action magnitude: a proper density, correct samples, useful gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtrrl.policy import TanhGaussian

BOX = TanhGaussian.for_box((-0.5,), (2.0,))  # the policy's box is [−2, 2]; the environment clips
Z = jnp.array([0.4, -0.3])  # head output (μ, s) for one action dimension


def density(policy, z, a):
    """π(a) from log_prob, via u = atanh(a / m)."""
    u = np.arctanh(a / np.asarray(policy.scale))
    return np.exp(np.asarray(jax.vmap(lambda ui: policy.log_prob(z, ui))(jnp.asarray(u)[:, None])))


def test_density_integrates_to_one_on_the_box():
    a = np.linspace(-2.0, 2.0, 200_001)[1:-1]
    p = density(BOX, Z, a)
    assert abs(np.trapezoid(p, a) - 1.0) < 2e-3


def test_density_matches_a_histogram_of_samples():
    keys = jax.random.split(jax.random.PRNGKey(0), 200_000)
    a = np.asarray(jax.vmap(lambda k: BOX.squash(BOX.sample(k, Z)))(keys))[:, 0]
    assert a.min() >= -2.0 and a.max() <= 2.0
    counts, edges = np.histogram(a, bins=25, range=(-2.0, 2.0), density=True)
    centres = 0.5 * (edges[1:] + edges[:-1])
    inner = slice(1, -1)  # the end bins hold the density's steep edges
    np.testing.assert_allclose(counts[inner], density(BOX, Z, centres)[inner], rtol=0.06)


def test_log_prob_sums_over_dimensions():
    policy = TanhGaussian((1.0, 3.0))
    z, u = jnp.array([0.1, -0.2, 0.3, 0.5]), jnp.array([0.2, -0.4])
    p0 = TanhGaussian((1.0,)).log_prob(z[jnp.array([0, 2])], u[:1])
    p1 = TanhGaussian((3.0,)).log_prob(z[jnp.array([1, 3])], u[1:])
    np.testing.assert_allclose(policy.log_prob(z, u), p0 + p1, rtol=1e-6)


def test_mean_gradient_of_log_prob_is_the_gaussian_score():
    """With u held constant, ∂ log π/∂μ = (u − μ)/σ² ≠ 0 (a reparameterised u would give 0)."""
    u = jnp.array([1.3])
    grad_mu = jax.grad(BOX.log_prob)(Z, u)[0]
    mu, sigma = BOX.split(Z)
    np.testing.assert_allclose(grad_mu, ((u - mu) / sigma**2)[0], rtol=1e-5)
    assert abs(float(grad_mu)) > 0.1


def test_the_reparameterised_log_prob_pushes_the_mean_by_2_tanh_u_and_is_the_density_at_that_sample():
    """The authors' gradient: ∂/∂μ log π(μ + σε) = 2·tanh(u) (the Gaussian part is constant in μ), ∂/∂σ = −1/σ +
    2·tanh(u)·ε, with u = μ + σε; its value is `log_prob` at that u."""
    policy = TanhGaussian((1.0, 2.0))
    z, u = jnp.array([0.3, -1.1, -0.4, 0.2]), jnp.array([0.9, -0.6])
    mu, sigma = policy.split(z)
    eps = policy.noise(z, u)
    np.testing.assert_allclose(mu + sigma * eps, u, rtol=1e-6)
    np.testing.assert_allclose(policy.reparam_log_prob(z, eps), policy.log_prob(z, u), rtol=1e-6)
    d_mu, d_sigma = jax.grad(lambda m, s: TanhGaussian((1.0, 2.0)).reparam_log_prob(
        jnp.concatenate([m, jnp.log(jnp.expm1(s - policy.sigma_min))]), eps), argnums=(0, 1))(mu, sigma)
    np.testing.assert_allclose(d_mu, 2.0 * np.tanh(u), rtol=1e-5)
    np.testing.assert_allclose(d_sigma, -1.0 / sigma + 2.0 * np.tanh(u) * eps, rtol=1e-4)
    textbook = jax.grad(policy.log_prob)(z, u)[:2]
    assert not np.allclose(textbook, 2.0 * np.tanh(u))  # the score of the sample taken is another direction


def test_the_policy_box_is_symmetric_with_the_maximum_magnitude():
    """CarRacing's [−1, 1]×[0, 1]×[0, 1] becomes [−1, 1]³: a pedal at rest (0) is u = 0, inside the box."""
    policy = TanhGaussian.for_box((-1.0, 0.0, 0.0), (1.0, 1.0, 0.2))
    assert policy.scale == (1.0, 1.0, 0.2)
    for mu in ([-50.0, 50.0, 0.0], [3.0, -3.0, 0.1]):
        a = np.asarray(policy.mode(jnp.array(mu + [0.0, 0.0, 0.0])))
        assert np.all(np.abs(a) <= np.asarray(policy.scale))
    np.testing.assert_allclose(policy.mode(jnp.zeros(6)), [0.0, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(policy.unsquash(np.array([0.0, 0.0, 0.0])), 0.0)
    assert TanhGaussian.for_box((-0.5,), (2.0,)).scale == (2.0,)


def test_sigma_is_bounded():
    mu, sigma = BOX.split(jnp.array([0.0, -1e3]))
    assert float(sigma[0]) == pytest.approx(BOX.sigma_min)
    _, sigma = BOX.split(jnp.array([0.0, 1e3]))
    assert float(sigma[0]) == pytest.approx(BOX.sigma_max)


def test_invalid_box_is_rejected():
    with pytest.raises(ValueError, match="low < high"):
        TanhGaussian.for_box((1.0,), (0.0,))
    with pytest.raises(ValueError, match="positive"):
        TanhGaussian((0.0, 1.0))


def test_a_censored_dimension_counts_the_probability_of_every_u_below_the_bound():
    from scipy.stats import norm

    p = TanhGaussian((1.0, 1.0))
    z = jnp.array([0.3, -0.2, 0.1, 0.4])
    mu, sigma = (np.asarray(v, np.float64) for v in p.split(z))
    u = jnp.array([0.0, 0.7])
    both = p.censored_log_prob(z, u, jnp.array([True, False]))
    density = lambda d: norm.logpdf(float(u[d]), mu[d], sigma[d]) - np.log(1 - np.tanh(float(u[d])) ** 2)
    np.testing.assert_allclose(both, norm.logcdf((0.0 - mu[0]) / sigma[0]) + density(1), rtol=1e-5)
    np.testing.assert_allclose(p.censored_log_prob(z, u, jnp.array([False, False])), p.log_prob(z, u), rtol=1e-6)


def test_correlated_noise_keeps_each_sample_marginal_and_correlates_successive_ones():
    """AR(1) exploration: every u_t is N(μ, σ) on its own, lag-1 correlation ρ, and the conditional density is
    the one the samples come from (its log-likelihood beats a white-noise model of the same samples)."""
    policy, rho = TanhGaussian((1.0, 1.0)), 0.9
    z = jnp.array([0.3, -0.2, 0.5, -1.0])
    mu, sigma = (np.asarray(v) for v in policy.split(z))

    def body(u_prev, key):
        u = policy.sample_correlated(key, z, z, u_prev, rho)
        return u, (u, policy.correlated_log_prob(z, u, z, u_prev, rho) - policy.log_prob(z, u))

    first = policy.sample(jax.random.PRNGKey(0), z)
    _, (us, gain) = jax.lax.scan(body, first, jax.random.split(jax.random.PRNGKey(1), 20000))
    eps = (np.asarray(us) - mu) / sigma
    np.testing.assert_allclose(eps.mean(axis=0), 0.0, atol=0.15)
    np.testing.assert_allclose(eps.std(axis=0), 1.0, atol=0.1)
    lag1 = [np.corrcoef(eps[:-1, d], eps[1:, d])[0, 1] for d in range(2)]
    np.testing.assert_allclose(lag1, rho, atol=0.02)
    # per step, the AR density gains −½ log(1 − ρ²) per dimension on average: ≈ 0.83 each for ρ = 0.9
    assert float(jnp.mean(gain)) == pytest.approx(-np.log(1 - rho**2), rel=0.1)
    np.testing.assert_allclose(policy.correlated_log_prob(z, first, z, first, 0.0), policy.log_prob(z, first))
