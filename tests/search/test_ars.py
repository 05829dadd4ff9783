"""ARS V2-t (Mania, Guy and Recht 2018, Algorithm 2): the update rule, the normalization, the driver."""

import numpy as np
import pytest

from wlps import ParameterError
from wlps.features import Identity, Polynomial
from wlps.policies import LinearGaussianPolicy
from wlps.policies.softmax import SoftmaxPolicy
from wlps.search.baselines.ars import ARS, BatchedARS, RunningMoments, ars_step, model_params


# ---------------------------------------------------------------------------- the update rule
def _paper_step(M, deltas, rp, rm, alpha, b):
    """Algorithm 2, line 7, one direction at a time (no numpy ordering helpers)."""
    N = len(rp)
    ranked = sorted(range(N), key=lambda k: (-max(rp[k], rm[k]), k))[:b]
    kept = [rp[k] for k in ranked] + [rm[k] for k in ranked]
    mean = sum(kept) / (2 * b)
    sigma = (sum((r - mean) ** 2 for r in kept) / (2 * b)) ** 0.5
    step = np.zeros_like(M)
    for k in ranked:
        step += (rp[k] - rm[k]) * deltas[k]
    return M + alpha / (b * sigma) * step, sigma, ranked


def _quadratic(M, opt):
    """A return whose optimum is ``opt``: ``-||M - opt||^2``."""
    return -np.sum((M - opt) ** 2, axis=(-2, -1))


def test_the_step_is_the_papers_rule_on_a_quadratic():
    g = np.random.default_rng(0)
    M, opt = g.standard_normal((2, 3)), g.standard_normal((2, 3))
    N, nu, alpha = 6, 0.1, 0.02
    d = g.standard_normal((N, 2, 3))
    rp, rm = _quadratic(M + nu * d, opt), _quadratic(M - nu * d, opt)
    for b in (1, 3, N):
        new, sigma = ars_step(M[None], d[None], rp[None], rm[None], alpha, b)
        want, want_sigma, ranked = _paper_step(M, d, rp, rm, alpha, b)
        np.testing.assert_allclose(new[0], want, rtol=0, atol=1e-13)
        np.testing.assert_allclose(sigma[0], want_sigma, rtol=1e-13)
    # top-b: the kept directions are those of the b largest max(r+, r-), and only they count
    _, _, ranked = _paper_step(M, d, rp, rm, alpha, 3)
    order = np.argsort(-np.maximum(rp, rm))
    assert ranked == list(order[:3])
    drop = order[3:]
    rp2, rm2 = rp.copy(), rm.copy()
    rp2[drop] -= 1e3  # worse still: the same top 3, so the same step
    rm2[drop] -= 1e3
    np.testing.assert_array_equal(ars_step(M[None], d[None], rp[None], rm[None], alpha, 3)[0],
                                  ars_step(M[None], d[None], rp2[None], rm2[None], alpha, 3)[0])


def test_sigma_r_makes_the_step_free_of_the_returns_scale_and_offset():
    g = np.random.default_rng(1)
    M, d = g.standard_normal((1, 2, 2)), g.standard_normal((1, 5, 2, 2))
    rp, rm = g.standard_normal((1, 5)), g.standard_normal((1, 5))
    a = ars_step(M, d, rp, rm, 0.05, 2)[0]
    b = ars_step(M, d, 7.0 * rp - 3.0, 7.0 * rm - 3.0, 0.05, 2)[0]
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-13)
    # equal returns carry no direction: no step (not a division by zero)
    same = np.full((1, 5), 4.0)
    new, sigma = ars_step(M, d, same, same, 0.05, 5)
    np.testing.assert_array_equal(new, M)
    assert sigma[0] == 0.0


def test_all_directions_is_the_v1_t_step():
    """b = N: the finite-difference step over every direction, scaled by the sd of all 2N returns."""
    g = np.random.default_rng(2)
    M, opt, nu, alpha, N = g.standard_normal((1, 3)), np.zeros((1, 3)), 0.05, 0.02, 8
    d = g.standard_normal((N, 1, 3))
    rp, rm = _quadratic(M + nu * d, opt), _quadratic(M - nu * d, opt)
    # on a quadratic the symmetric difference is exact: r+ - r- = -4 nu <delta, M - opt>
    np.testing.assert_allclose(rp - rm, -4 * nu * np.einsum("kij,ij->k", d, M - opt), atol=1e-12)
    want = M + alpha / (N * np.concatenate([rp, rm]).std()) * np.einsum("k,kij->ij", rp - rm, d)
    np.testing.assert_allclose(ars_step(M[None], d[None], rp[None], rm[None], alpha, N)[0][0], want, atol=1e-14)


def test_ars_converges_to_the_optimum_of_a_deterministic_quadratic():
    """Returns ``-||theta - theta*||^2`` of the controllers' parameters, on input rows of mean 0
    and sd 1 (so the normalization is the identity after the first batch and theta = M).

    The tolerance, from the rule: on a quadratic the symmetric differences are exact,
    ``r+ - r- = -4 nu <d, e>`` for the error ``e``, so the optimum is a fixed point (every
    difference 0). Far from it (``||e|| >> nu``) ``sigma_R ~ 2 nu ||e||`` and the step is
    ``-(2 alpha / b) sum <e/||e||, d_k> d_k``, of mean ``-2 alpha e / ||e||``: the error falls by
    about ``2 alpha = 0.04`` per iteration (the sd of 20 iterations' progress is about
    ``2 alpha sqrt(20 / b) = 0.06``, so 0.8 +- 0.25 is four sd). Near it ``sigma_R`` is the spread
    of ``nu^2 ||d||^2`` and the error contracts geometrically, by far less than 0.8 per
    iteration: after the ~36 iterations of the first phase, 150 more leave < 0.8^150 ~ 3e-15.
    """
    model = LinearGaussianPolicy(Polynomial(1, d_x=2), variance=0.5)
    X = np.random.default_rng(5).standard_normal((16, 2))
    X = (X - X.mean(axis=0)) / X.std(axis=0)
    opt = np.array([0.7, -1.2, 0.4])
    alpha = 0.02
    method = BatchedARS(model, np.zeros((1, 3)), [np.random.default_rng(6)], directions=8, step_size=alpha,
                        noise=0.05)
    errors = [np.linalg.norm(opt)]
    for t in range(200):
        table = method.propose()[0]  # (16, 3): one row per episode of one step
        R = -np.sum((table - opt) ** 2, axis=1)[None]
        assert method.update(X[None], np.zeros((1, 16)), R, np.ones(1, bool)).all()
        errors.append(np.linalg.norm(method.params[0] - opt))
    assert abs((errors[0] - errors[20]) - 20 * 2 * alpha) < 0.25
    assert errors[-1] < 1e-9


# ---------------------------------------------------------------------------- normalization (V2)
def test_running_moments_are_those_of_all_rows():
    g = np.random.default_rng(3)
    batches = [g.standard_normal((2, n, 3)) * [1.0, 5.0, 0.1] + [2.0, -1.0, 0.0] for n in (7, 1, 30, 4)]
    m = RunningMoments(2, 3)
    for Z in batches:
        m.add(Z, np.array([True, True]))
    rows = np.concatenate(batches, axis=1)
    np.testing.assert_allclose(m.mean, rows.mean(axis=1), rtol=1e-12)
    np.testing.assert_allclose(m.var, rows.var(axis=1), rtol=1e-12)
    assert list(m.count) == [42, 42]
    # a trial that is not alive keeps its moments
    m.add(g.standard_normal((2, 5, 3)) + 100.0, np.array([False, True]))
    np.testing.assert_allclose(m.mean[0], rows[0].mean(axis=0), rtol=1e-12)
    assert list(m.count) == [42, 47]


def _fed(model, seed=4):
    """A BatchedARS on ``model`` that has seen two batches (non-trivial moments)."""
    g = np.random.default_rng(seed)
    method = BatchedARS(model, 0.3 * g.standard_normal((1, model.n_params)), [np.random.default_rng(seed)],
                        directions=3)
    for _ in range(2):
        method.propose()
        X = g.standard_normal((1, 6 * 5, 3)) * [3.0, 0.2, 1.0] + [1.0, 2.0, -4.0]
        assert method.update(X, np.zeros((1, 30)), g.standard_normal((1, 30)), np.ones(1, bool)).all()
    return method


@pytest.mark.parametrize("bias", [True, False])
def test_controllers_act_with_m_on_the_normalized_inputs(bias):
    """The model's mean action of every controller is ``M (phi - mu) / sd`` (the constant
    feature entering as 1); without a constant feature the inputs are only scaled."""
    model = LinearGaussianPolicy(Identity(d_x=3, bias=bias), d_u=2)
    method = _fed(model)
    X = np.random.default_rng(9).standard_normal((11, 3))
    Phi = model.features.transform(X)
    m = method.moments_
    if bias:
        z = np.concatenate([np.ones((11, 1)), (Phi[:, 1:] - m.mean[0, 1:]) / np.sqrt(m.var[0, 1:])], axis=1)
    else:
        z = Phi / np.sqrt(m.var[0])
    np.testing.assert_allclose(model.mean(method.params[0], X), z @ method.M_[0].T, atol=1e-12)
    table = method.propose()[0]
    M = method.M_[0]
    for e, row in enumerate(table):
        k, sign = divmod(e, 2)
        Mk = M + (1 - 2 * sign) * method.noise * method._deltas[0, k]
        np.testing.assert_allclose(model.mean(row, X), z @ Mk.T, atol=1e-12)
    # set_params is the inverse map: it moves nothing
    before = method.M_.copy()
    method.set_params(method.params)
    np.testing.assert_allclose(method.M_, before, atol=1e-12)


def test_a_softmax_controller_takes_the_argmax_of_the_ars_outputs():
    model = SoftmaxPolicy(Polynomial(1, d_x=3), 3)
    method = _fed(model)
    assert method.M_.shape == (1, 3, 4)  # one row per action, as sb3-contrib's linear policy
    X = np.random.default_rng(8).standard_normal((200, 3)) * 3.0
    m = method.moments_
    z = np.concatenate([np.ones((200, 1)), (X - m.mean[0, 1:]) / np.sqrt(m.var[0, 1:])], axis=1)
    table = method.propose()[0]
    for e, row in enumerate(table):
        k, sign = divmod(e, 2)
        Mk = method.M_[0] + (1 - 2 * sign) * method.noise * method._deltas[0, k]
        greedy = model.bind(row).greedy(X)
        np.testing.assert_array_equal(greedy, np.argmax(z @ Mk.T, axis=1))
        assert len(set(greedy)) > 1  # the check is not vacuous


def test_model_params_keeps_a_learned_variance_fixed():
    model = LinearGaussianPolicy(Polynomial(1), variance=0.7, learn_variance=True)
    method = BatchedARS(model, np.array([[0.1, -0.5, 0.7]]), [np.random.default_rng(0)], directions=2)
    assert np.all(method.propose()[0, :, 2] == 0.7) and method.params[0, 2] == 0.7
    p = model_params(model, np.ones((1, 1, 2)), np.ones((1, 2)), np.zeros((1, 2)), 0, np.array([[0.7]]))
    np.testing.assert_array_equal(p, [[1.0, 1.0, 0.7]])


def test_settings_are_checked():
    model = LinearGaussianPolicy(Polynomial(1))
    with pytest.raises(ParameterError, match="top"):
        ARS(model, [0.0, 0.0], rng=np.random.default_rng(0), directions=4, top=5)
    with pytest.raises(TypeError, match="n_delta"):
        ARS(model, [0.0, 0.0], rng=np.random.default_rng(0), n_delta=4)
    with pytest.raises(TypeError, match="Generator"):
        ARS(model, [0.0, 0.0], rng=0)


# ---------------------------------------------------------------------------- through the driver
def _counting(monkeypatch):
    """Count every sub-environment step the driver's vector envs take."""
    import wlps.rollout as rollout

    made, count = rollout.make_vector_env, [0]

    def make(*args, **kwargs):
        envs = made(*args, **kwargs)
        step = envs.step

        def counted(actions):
            count[0] += envs.num_envs
            return step(actions)

        envs.step = counted
        return envs

    monkeypatch.setattr(rollout, "make_vector_env", make)
    return count


@pytest.mark.parametrize("env_id, samples", [("CartPole-v1", 2000), ("Pendulum-v1", 800)])
def test_ars_runs_through_the_driver_counts_every_step_and_is_reproducible(env_id, samples, monkeypatch):
    """Discrete (argmax of the linear outputs) and Box actions: the zero-policy batch is the
    first iteration, then 2 ARS iterations of M = samples // H episodes; every step counted."""
    from wlps.training import GymRunConfig, train

    count = _counting(monkeypatch)
    cfg = GymRunConfig.for_task(env_id, baseline="ars", iterations=3, samples=samples, features="poly:1",
                                eval_episodes=2)
    a = train(cfg)
    assert count[0] == a.samples == a.env_steps[-1] >= 3 * samples
    b = train(cfg)
    np.testing.assert_array_equal(a.params, b.params)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert a.evaluation.mean == b.evaluation.mean
    assert a.params.shape == (a.model.n_params,) and not np.allclose(a.params, 0)
    assert a.stop_reason == "max_iter"


def test_a_gaussian_only_baseline_still_refuses_discrete_actions():
    from wlps.training import GymRunConfig, train

    with pytest.raises(ParameterError, match="pgpe acts with Gaussian policies only.*ars"):
        train(GymRunConfig.for_task("CartPole-v1", baseline="pgpe", iterations=2, samples=1000))


def test_an_odd_number_of_episodes_is_refused_by_name():
    """2N episodes of N symmetric pairs cannot fill 3 sub-environments: a ParameterError that
    says which samples would, not a shape error from the sampler."""
    from wlps.training import GymRunConfig, train

    with pytest.raises(ParameterError, match="samples: ars acts with 2 parameter vectors.*samples = 1000 or 2000"):
        train(GymRunConfig.for_task("CartPole-v1", baseline="ars", iterations=2, samples=1500))
