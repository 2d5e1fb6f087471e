"""Random-direction controls (rtrrl.perturb): the same per-leaf distance as the fine-tuned actor, other directions."""

import equinox as eqx
import jax
import numpy as np

from rtrrl.model import build_network
from rtrrl.perturb import distance, random_directions


def test_random_directions_keep_each_leafs_distance_and_leave_the_fine_tuned_direction():
    before = build_network("lrcssm", 5, 16, 6, jax.random.PRNGKey(0), {})
    step = jax.tree.map(lambda x: 0.01 * jax.random.normal(jax.random.PRNGKey(1), x.shape, x.dtype),
                        eqx.filter(before, eqx.is_inexact_array))
    after = eqx.apply_updates(before, step)
    controls = random_directions(before, after, 3, seed=0)
    flat = lambda m: jax.tree.leaves(eqx.filter(m, eqx.is_inexact_array))
    delta = [np.ravel(np.asarray(y) - np.asarray(x)) for x, y in zip(flat(before), flat(after))]
    for control in controls:
        moved = [np.ravel(np.asarray(y) - np.asarray(x)) for x, y in zip(flat(before), flat(control))]
        for d, m in zip(delta, moved):
            np.testing.assert_allclose(np.linalg.norm(m), np.linalg.norm(d), rtol=1e-4)
        big = max(range(len(delta)), key=lambda i: delta[i].size)  # the largest leaf: a random direction is ⟂ Δ
        cosine = delta[big] @ moved[big] / (np.linalg.norm(delta[big]) * np.linalg.norm(moved[big]))
        assert abs(cosine) < 0.3
        np.testing.assert_allclose(distance(before, control), distance(before, after), rtol=1e-4)
    assert not np.array_equal(flat(controls[0])[0], flat(controls[1])[0])  # each control its own direction
