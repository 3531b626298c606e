"""The merge decimator: hand-worked moment matches, exact counts, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import logit, make_set

from phgs_cli.errors import UsageError
from phgs_cli.reduce.covariance import covariances, rotmat_to_quat
from phgs_cli.reduce.merge import MergeOptions, merge_reduce

P = 1.6075  # Thomsen's exponent, written out here independently of the module


def thomsen_area(a, b, c):
    return 4 * math.pi * (((a * b) ** P + (a * c) ** P + (b * c) ** P) / 3) ** (1 / P)


def full_cov(gs, i):
    c = covariances(gs.quats[i : i + 1], gs.log_scales[i : i + 1])[0]
    return np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])


def test_two_equal_spheres_merge_by_hand():
    # Two unit spheres at x = -1 and x = +1, opacity 0.5: equal weights 0.5 * 4 pi each, so
    # the mean is 0 and the covariance diag(1 + 1, 1, 1) (own variance plus the spread).
    gs = make_set([[-1, 0, 0], [1, 0, 0]], [[0, 0, 0]] * 2, [0.5, 0.5], [[0.2, 0, 0], [0, 0.4, 0]])
    out = merge_reduce(gs, 1).gaussians
    assert len(out) == 1
    np.testing.assert_allclose(out.means[0], [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(full_cov(out, 0), np.diag([2.0, 1.0, 1.0]), atol=1e-5)
    w = 2 * 0.5 * thomsen_area(1, 1, 1)
    alpha = min(1.0, w / thomsen_area(math.sqrt(2), 1, 1))
    assert out.opacities[0] == pytest.approx(alpha, rel=1e-5)
    np.testing.assert_allclose(out.sh_dc[0], [0.1, 0.2, 0.0], atol=1e-6)


def test_unequal_weights_merge_by_hand():
    # Same spheres, opacities 0.8 and 0.2: weight shares 0.8 / 0.2.
    gs = make_set([[0, 0, 0], [0, 0, 2]], [[0, 0, 0]] * 2, [0.8, 0.2], [[1, 0, 0], [0, 0, 1]])
    out = merge_reduce(gs, 1).gaussians
    mean = 0.2 * 2.0
    np.testing.assert_allclose(out.means[0], [0, 0, mean], atol=1e-6)
    var_z = 0.8 * (1 + mean**2) + 0.2 * (1 + (2 - mean) ** 2)
    np.testing.assert_allclose(full_cov(out, 0), np.diag([1.0, 1.0, var_z]), atol=1e-5)
    np.testing.assert_allclose(out.sh_dc[0], [0.8, 0.0, 0.2], atol=1e-6)


def test_coincident_duplicates_merge_back_with_their_ink():
    # A duplicated Gaussian merges into itself: same mean, covariance and colour, and the
    # opacity doubles (the weights add, the area stays).
    rng = np.random.default_rng(3)
    q = rng.normal(size=(1, 4))
    base = make_set([[0.3, -0.2, 2.0]], [[-1.0, -1.5, -2.0]], [0.3], [[0.5, -0.1, 0.2]], quats=q)
    gs = base.subset(np.array([0, 0]))
    out = merge_reduce(gs, 1).gaussians
    np.testing.assert_allclose(full_cov(out, 0), full_cov(base, 0), rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(out.means[0], base.means[0], atol=1e-6)
    assert out.opacities[0] == pytest.approx(0.6, rel=1e-4)


def test_rotmat_to_quat_round_trips_covariances():
    rng = np.random.default_rng(0)
    v = np.linalg.qr(rng.normal(size=(50, 3, 3)))[0]
    v[np.linalg.det(v) < 0, :, 2] *= -1
    ls = rng.normal(size=(50, 3))
    full = np.einsum("nij,nj,nkj->nik", v, np.exp(2 * ls), v)
    c = covariances(rotmat_to_quat(v), ls)
    np.testing.assert_allclose(c, full[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], atol=1e-10)


def random_scene(n, seed=0, sh=3):
    rng = np.random.default_rng(seed)
    return make_set(
        rng.uniform(-1, 1, size=(n, 3)) + [0, 0, 3],
        rng.uniform(-4, -2, size=(n, 3)),
        rng.uniform(0.05, 0.95, size=n),
        rng.normal(size=(n, 3)),
        quats=rng.normal(size=(n, 4)),
        sh_rest=rng.normal(size=(n, sh, 3)).astype(np.float32),
    )


@pytest.mark.parametrize("m", [1, 7, 500, 999, 1000])
def test_exact_count(m):
    out = merge_reduce(random_scene(1000), m)
    assert len(out.gaussians) == m
    assert out.parts.sum() == 1000  # every input Gaussian lands in exactly one output
    assert len(np.unique(out.representative)) == m


@pytest.mark.parametrize(
    ("n", "m", "options", "want"),
    [
        (1000, 500, MergeOptions(), 8),  # a budget of 500: half the set
        (1000, 900, MergeOptions(), 4),  # 100 merges, a tenth: the final width
        (1000, 875, MergeOptions(), 4),  # 125, exactly an eighth
        (1000, 874, MergeOptions(), 8),  # 126
        (1000, 990, MergeOptions(final_neighbours=16), 8),  # never above neighbours
        (1000, 990, MergeOptions(final_neighbours=2), 2),
        (1000, 10, MergeOptions(pass_share=0.1), 8),  # 100 merges, but not the last pass
        (1000, 920, MergeOptions(pass_share=0.1), 4),  # the last
        (3, 2, MergeOptions(), 2),  # never more than the others
    ],
)
def test_a_pass_lists_its_width_by_its_budget(n, m, options, want):
    from phgs_cli.reduce.merge_options import pass_neighbours

    assert pass_neighbours(options, n, m) == want


def test_the_last_pass_lists_the_final_width_and_the_count_is_exact(monkeypatch):
    import phgs_cli.reduce.merge as merge

    widths = []
    real = merge.contract_neighbours

    def spy(nbr, partner, mu, k):
        widths.append(k)
        return real(nbr, partner, mu, k)

    monkeypatch.setattr(merge, "contract_neighbours", spy)
    gs = random_scene(2000, seed=3)
    # 2000 -> ~1060 -> 1000: the second pass merges about 60, under an eighth of the set.
    for final in (1, 3):
        widths.clear()
        out = merge_reduce(gs, 1000, options=MergeOptions(final_neighbours=final))
        assert len(out.gaussians) == 1000 and out.parts.sum() == 2000
        assert widths and widths[-1] == final
    # r = 0.25 of 2000: the passes before the last keep the full width.
    widths.clear()
    merge_reduce(gs, 500)
    assert widths[0] == 8


def test_deterministic_and_untouched_rows_are_bit_identical():
    gs = random_scene(2000, seed=1)
    a = merge_reduce(gs, 1400, options=MergeOptions(pass_share=0.25))
    b = merge_reduce(gs, 1400, options=MergeOptions(pass_share=0.25))
    for name, arr in a.gaussians.param_arrays().items():
        assert np.array_equal(arr, b.gaussians.param_arrays()[name]), name
    single = a.parts == 1
    src = a.representative[single]
    for name, arr in a.gaussians.param_arrays().items():
        assert np.array_equal(arr[single], gs.param_arrays()[name][src]), name


def test_total_ink_is_kept_where_no_opacity_saturates():
    # Mass conservation: sum(alpha * area) is the same before and after merging, unless a
    # merged opacity hit its cap of 1 (faint splats here, so it cannot).
    gs = random_scene(1000, seed=2)
    gs.opacity_logits[:] = logit(0.05)
    out = merge_reduce(gs, 400).gaussians

    def ink(s):
        sc = s.scales.astype(np.float64)
        return float((s.opacities * thomsen_area(sc[:, 0], sc[:, 1], sc[:, 2])).sum())

    assert ink(out) == pytest.approx(ink(gs), rel=1e-3)


def test_edges_keep_detail_where_the_image_has_it():
    # Half the Gaussians sit on a strong image edge: with image guidance they are merged
    # less than the flat half.
    gs = random_scene(2000, seed=4)
    edge = np.zeros(2000)
    edge[:1000] = 1.0
    out = merge_reduce(gs, 1000, edge, MergeOptions(edge_weight=16.0))
    on_edge = out.representative < 1000
    parts_edge = out.parts[on_edge].sum() / on_edge.sum()
    parts_flat = out.parts[~on_edge].sum() / (~on_edge).sum()
    assert parts_edge < parts_flat


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"neighbours": 0}, "merge neighbours must be 1..64, got 0"),
        ({"edge_weight": -1.0}, "merge edge weight must be >= 0, got -1.0"),
        ({"pass_share": 0.0}, "merge pass share must be in (0, 0.5], got 0.0"),
        ({"final_neighbours": 0}, "merge final neighbours must be 1..64, got 0"),
        ({"final_neighbours": 65}, "merge final neighbours must be 1..64, got 65"),
    ],
)
def test_bad_options(kwargs, message):
    with pytest.raises(UsageError) as e:
        MergeOptions(**kwargs)
    assert str(e.value) == message


def test_bad_count():
    with pytest.raises(UsageError, match="cannot keep 11 of 10 Gaussians"):
        merge_reduce(random_scene(10), 11)


def _pair(means, log_scales, alphas, dc, quats=None):
    gs = make_set(means, log_scales, alphas, dc, quats=quats)
    mu = gs.means.astype(np.float64)
    cov = covariances(gs.quats, gs.log_scales)
    alpha = gs.opacities.astype(np.float64)
    sc = gs.scales.astype(np.float64)
    mass = alpha * np.array([thomsen_area(*s) for s in sc])
    color = gs.sh_dc.astype(np.float64)
    nbr = np.array([[1], [0]], dtype=np.int64)
    return gs, mu, cov, alpha, mass, color, nbr


def _density(x, mean, cov):
    d = x - mean
    q = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    return np.exp(-0.5 * q)  # unnormalised, as the emitted field is


def test_l2_cost_matches_a_numerical_integral():
    from phgs_cli.reduce.merge_costs import l2_costs

    rng = np.random.default_rng(7)
    gs, mu, cov, alpha, mass, color, nbr = _pair(
        [[0, 0, 0], [0.4, 0.1, -0.2]], [[-1.2, -1.0, -1.4], [-1.0, -1.3, -1.1]], [0.7, 0.4],
        [[0.3, -0.2, 0.1], [-0.1, 0.4, 0.2]], quats=rng.normal(size=(2, 4)),
    )  # fmt: skip
    got = l2_costs(mu, cov, alpha, mass, 0.5 + 0.28209479177387814 * color, np.zeros(2),
                     np.ones(2), nbr, 0.0, 0.0)[0, 0]  # fmt: skip
    merged = merge_reduce(gs, 1).gaussians
    m_mu, m_cov = merged.means[0].astype(np.float64), full_cov(merged, 0)
    axis = np.linspace(-1.6, 2.0, 90)
    x = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    base = 0.5 + 0.28209479177387814 * color
    field = np.zeros((len(x), 3))
    for k in range(2):
        c = np.array([[cov[k, 0], cov[k, 1], cov[k, 2]], [cov[k, 1], cov[k, 3], cov[k, 4]],
                      [cov[k, 2], cov[k, 4], cov[k, 5]]])  # fmt: skip
        field += alpha[k] * base[k] * _density(x, mu[k], c)[:, None]
    m_base = 0.5 + 0.28209479177387814 * merged.sh_dc[0].astype(np.float64)
    field -= merged.opacities[0] * m_base * _density(x, m_mu, m_cov)[:, None]
    integral = (field**2).sum() * (axis[1] - axis[0]) ** 3
    colour = 4 * math.pi * 1e-6 * ((base[0] - base[1]) ** 2).sum()
    assert got == pytest.approx(integral + colour, rel=2e-3)


def test_the_l2_cost_is_the_merge_cost_when_chosen(monkeypatch):
    from phgs_cli.reduce import merge, merge_costs

    calls = []

    def l2_costs(*args):
        calls.append(len(args[0]))
        return merge_costs.l2_costs(*args)

    monkeypatch.setattr(merge, "l2_costs", l2_costs)
    rng = np.random.default_rng(3)
    gs = make_set(rng.normal(size=(60, 3)), np.full((60, 3), -2.0), rng.uniform(0.2, 0.9, 60),
                  rng.normal(0, 0.5, (60, 3)))  # fmt: skip
    assert len(merge_reduce(gs, 30).gaussians) == 30 and not calls
    out = merge_reduce(gs, 30, options=MergeOptions(cost="l2"))
    assert len(out.gaussians) == 30 and calls[0] == 60


def test_kl_cost_is_zero_for_a_duplicate_and_near_monte_carlo_otherwise():
    from phgs_cli.reduce.merge_costs import kl_costs

    gs, mu, cov, alpha, mass, color, nbr = _pair(
        [[0, 0, 0], [0, 0, 0]], [[-1, -1, -1]] * 2, [0.5, 0.5], [[0.1, 0.1, 0.1]] * 2
    )
    z = np.zeros(2)
    assert kl_costs(mu, cov, mass, color, z, z + 1, nbr, 0.0, 0.0)[0, 0] == pytest.approx(
        0, abs=1e-9
    )
    gs, mu, cov, alpha, mass, color, nbr = _pair(
        [[0, 0, 0], [0.8, 0.0, 0.0]], [[-1, -1, -1]] * 2, [0.5, 0.3], [[0.1, 0.1, 0.1]] * 2
    )
    got = kl_costs(mu, cov, mass, color, z, z + 1, nbr, 0.0, 0.0)[0, 0]
    # Monte Carlo KL(p || q) for the mixture p and its moment match q.
    rng = np.random.default_rng(0)
    p = mass / mass.sum()
    full = [np.diag(np.exp(2 * gs.log_scales[k].astype(np.float64))) for k in range(2)]
    pick = rng.random(200_000) < p[0]
    x = np.where(pick[:, None], rng.multivariate_normal(mu[0], full[0], 200_000),
                 rng.multivariate_normal(mu[1], full[1], 200_000))  # fmt: skip

    def logn(x, m, c):
        d = x - m
        return -0.5 * (np.einsum("ni,ij,nj->n", d, np.linalg.inv(c), d)
                       + np.log(np.linalg.det(c)) + 3 * np.log(2 * np.pi))  # fmt: skip

    log_p = np.logaddexp(
        np.log(p[0]) + logn(x, mu[0], full[0]), np.log(p[1]) + logn(x, mu[1], full[1])
    )
    m = p[0] * mu[0] + p[1] * mu[1]
    q = sum(p[k] * (full[k] + np.outer(mu[k] - m, mu[k] - m)) for k in range(2))
    kl = float(np.mean(log_p - logn(x, m, q)))
    assert kl > 0.01
    # Six sigma points per component are exact for quadratics, not for the log of a mixture:
    # the estimate is the right size, and it grows with the separation as the true KL does.
    assert 0.5 < got / kl < 2.0
    costs = []
    for sep in (0.4, 0.8, 1.6):
        _, mu2, cov2, _, mass2, color2, _ = _pair(
            [[0, 0, 0], [sep, 0.0, 0.0]], [[-1, -1, -1]] * 2, [0.5, 0.3], [[0.1, 0.1, 0.1]] * 2
        )
        costs.append(kl_costs(mu2, cov2, mass2, color2, z, z + 1, nbr, 0.0, 0.0)[0, 0])
    assert costs[0] < costs[1] < costs[2]
