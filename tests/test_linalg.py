"""The written-out Cholesky and triangular solves (`mjcomm.physics.linalg`) against LAPACK through
`jax.lax.linalg`, and the physics step that uses them against C MuJoCo and `mjx.step`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core
from mujoco import mjx
from numpy.testing import assert_allclose

from mjcomm.core import config as C
from mjcomm.physics import arm as A
from mjcomm.physics import linalg as L
from tests.test_arm import K, c_reference

from .conftest import REPO, check_jit


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def spd(rng, batch, n):
    a = rng.normal(size=(batch, n, n))
    return a @ a.transpose(0, 2, 1) + n * np.eye(n)


def test_cholesky_and_solves_match_lapack(x64):
    rng = np.random.default_rng(0)
    a = spd(rng, 3, 12)
    a_lower_only = np.tril(a) + np.triu(rng.normal(size=a.shape), 1)  # potrf reads the lower
    factor = np.asarray(L.cholesky_lower(jnp.asarray(a_lower_only)))
    assert_allclose(factor, np.asarray(jax.lax.linalg.cholesky(a)), rtol=1e-12, atol=1e-12)
    b = rng.normal(size=(3, 12, 2))
    for lower in (True, False):
        t = factor if lower else factor.transpose(0, 2, 1)
        t = t + (np.triu(rng.normal(size=t.shape), 1) if lower else 0)  # other triangle unread
        for transpose_a in (False, True):
            for unit_diagonal in (False, True):
                params = dict(
                    left_side=True,
                    lower=lower,
                    transpose_a=transpose_a,
                    conjugate_a=False,
                    unit_diagonal=unit_diagonal,
                )
                ours = L.triangular_solve(jnp.asarray(t), jnp.asarray(b), **params)
                ref = jax.lax.linalg.triangular_solve(jnp.asarray(t), jnp.asarray(b), **params)
                assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="unknown linalg 'lu'"):
        L.with_linalg(lambda x: x, "lu")
    with pytest.raises(C.ConfigError, match="linalg='lu': use one of"):
        C.from_dict(dict(linalg="lu"))


@pytest.mark.parametrize(
    "lhs_shape, rhs_shape, dimension_numbers",
    [
        ((3, 4), (4, 5), (((1,), (0,)), ((), ()))),  # matrix product
        ((12, 12), (12,), (((1,), (0,)), ((), ()))),  # matrix-vector
        ((2, 3, 4), (2, 4), (((2,), (1,)), ((0,), (0,)))),  # batched
        ((2, 3, 4), (4, 3, 2), (((1, 2), (1, 0)), ((), ()))),  # two contracted axes, permuted
        ((6, 2, 3), (2, 3, 6), (((2,), (1,)), ((1,), (0,)))),  # batch axis not leading
        ((3,), (4,), (((), ()), ((), ()))),  # outer product
    ],
)
def test_dot_general_matches_lax(x64, lhs_shape, rhs_shape, dimension_numbers):
    rng = np.random.default_rng(4)
    lhs, rhs = (jnp.asarray(rng.normal(size=s)) for s in (lhs_shape, rhs_shape))
    ours = L.dot_general(lhs, rhs, dimension_numbers=dimension_numbers)
    ref = jax.lax.dot_general(lhs, rhs, dimension_numbers)
    assert ours.shape == ref.shape
    assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-12, atol=1e-12)


def test_fused_indexing_matches_jnp_with_gradients(x64):
    """Gathers and scatters with constant indices, written out, give jnp's values and
    gradients; reverse mode then runs no scatter-add."""
    rng = np.random.default_rng(5)
    order = np.array([3, 4, 5, 0, 1, 1, 7])  # runs, a repeat, a step back
    spots = np.array([[0, 2], [5, 1]])

    def fn(x, y):
        index = jnp.asarray(order) % 8  # index arithmetic on constants: folded
        a = x[index]  # gather
        b = x.reshape(2, 4)[:, 1:3]  # gather-free slice
        c = jnp.zeros((6, 3)).at[spots[:, 0], spots[:, 1]].add(y)  # scatter-add
        d = x.reshape(2, 4).at[1, jnp.array([0, 3])].set(y)  # scatter
        m = jnp.sin(x).reshape(2, 4)  # several slices of one array, overlapping, on two axes
        e = m[0, 1:3] * m[1, 0] + m[:, 2].sum() * m[1, 3] + m[0:2, 0:2].sum()
        f = jnp.sum(jnp.sin(a) * a) + jnp.sum(b**2) + jnp.sum(jnp.cos(c)) + jnp.sum(d**3)
        return f + jnp.sum(e**2)

    x, y = jnp.asarray(rng.normal(size=8)), jnp.asarray(rng.normal(size=2))
    fused = L.unrolled(fn, fused=True)
    assert_allclose(float(fused(x, y)), float(fn(x, y)), rtol=1e-13)
    ours = jax.grad(fused, argnums=(0, 1))(x, y)
    ref = jax.grad(fn, argnums=(0, 1))(x, y)
    for g, r in zip(ours, ref, strict=True):
        assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-12, atol=1e-13)
    names = ("gather", "scatter", "scatter-add")
    assert _targets(jax.make_jaxpr(jax.grad(fn))(x, y).jaxpr, names) >= 4
    assert _targets(jax.make_jaxpr(jax.grad(fused))(x, y).jaxpr, names) == 0
    # the gather's and m's slices transpose to concatenations; the one pad is b's single slice
    assert _targets(jax.make_jaxpr(jax.grad(fn))(x, y).jaxpr, ("pad",)) >= 5
    assert _targets(jax.make_jaxpr(jax.grad(fused))(x, y).jaxpr, ("pad",)) == 1


def _targets(jaxpr: core.Jaxpr, names=("cholesky", "triangular_solve")) -> int:
    count = 0
    for eqn in jaxpr.eqns:
        count += eqn.primitive.name in names
        for v in eqn.params.values():
            if isinstance(v, core.ClosedJaxpr):
                count += _targets(v.jaxpr, names)
            elif isinstance(v, core.Jaxpr):
                count += _targets(v, names)
    return count


def test_unrolled_step_equals_mjx_step_and_leaves_no_library_solve(x64):
    """On the two-link test arm (a coupled tree of 6 hinges; its step compiles in a fraction of
    arm4's time): every rewrite's values and gradients equal mjx.step's to float64 rounding.
    The rollouts against C MuJoCo below run on arm4."""
    arm = A.load_arm(str(REPO / "tests" / "assets" / "arm2.xml"))  # float64 under x64
    d0 = arm.init_data()

    def physics(qpos, qvel, ctrl):
        d = mjx.step(arm.model, d0.replace(qpos=qpos, qvel=qvel, ctrl=ctrl))
        return d.qpos, d.qvel, d.actuator_force

    rng = np.random.default_rng(1)
    args = (
        d0.qpos + 0.3 * jnp.asarray(rng.normal(size=arm.nq)),
        jnp.asarray(rng.normal(size=arm.nv)),
        jnp.asarray(rng.uniform(arm.ctrl_low, arm.ctrl_high)),
    )
    unrolled = L.unrolled(physics)
    fused = L.with_linalg(physics, "fused")
    assert _targets(jax.make_jaxpr(physics)(*args).jaxpr) >= 2  # mjx.step has them ...
    assert _targets(jax.make_jaxpr(unrolled)(*args).jaxpr) == 0  # ... and none is left
    dots = ("dot_general",)
    assert _targets(jax.make_jaxpr(unrolled)(*args).jaxpr, dots) >= 10  # products stay ...
    assert _targets(jax.make_jaxpr(fused)(*args).jaxpr, (*dots, "cholesky")) == 0  # ... or not
    indexing = ("gather", "scatter", "scatter-add")
    assert _targets(jax.make_jaxpr(physics)(*args).jaxpr, indexing) >= 100
    assert _targets(jax.make_jaxpr(fused)(*args).jaxpr, indexing) <= 5
    every = check_jit(lambda *a: (unrolled(*a), fused(*a), physics(*a)))(*args)
    for ours, fused_ours, ref in zip(*every, strict=True):
        assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-12, atol=1e-12)
        assert_allclose(np.asarray(fused_ours), np.asarray(ref), rtol=1e-12, atol=1e-12)
    # and the fused step's gradient is mjx.step's (every rewrite at once, in reverse mode)
    weights = [jnp.asarray(rng.normal(size=x.shape)) for x in every[2]]

    def grad_of(f):
        def loss(*a):
            return sum(jnp.sum(w * x) for w, x in zip(weights, f(*a), strict=True))

        return jax.grad(loss, (0, 1, 2))

    grads = check_jit(lambda *a: (grad_of(fused)(*a), grad_of(physics)(*a)))(*args)
    for ours, ref in zip(*grads, strict=True):
        assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-10, atol=1e-10)
    # fused_batch_last: the fused step for a batch of two (batch the last axis inside), its
    # values and its gradient (the recomputing custom rule) against mjx.step's
    batch = [jnp.stack([x, x * 0.9]) for x in args]
    batch_last = jax.vmap(L.with_linalg(physics, "fused_batch_last"))
    every = check_jit(lambda *a: (batch_last(*a), jax.vmap(physics)(*a)))(*batch)
    for ours, ref in zip(*every, strict=True):
        assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-12, atol=1e-12)
    weights = [jnp.asarray(rng.normal(size=x.shape)) for x in every[1]]
    grads = check_jit(lambda *a: (grad_of(batch_last)(*a), grad_of(jax.vmap(physics))(*a)))(*batch)
    for ours, ref in zip(*grads, strict=True):
        assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-10, atol=1e-10)


def test_cholesky_and_solve_gradients_match_lapack(x64):
    """Reverse mode through the written-out pieces equals reverse mode through LAPACK's; the
    rest of an unrolled step binds mjx.step's own primitives, so its gradient is mjx.step's.

    The matrix is a = s + sᵀ + c: a symmetric function of s, as the mass matrix is of the
    state. (The written-out factor reads only a's lower triangle, LAPACK's rule both, so their
    gradients with respect to a's two triangles split differently; for a symmetric a they sum
    to the same.)"""
    rng = np.random.default_rng(3)
    s = jnp.asarray(rng.normal(size=(2, 12, 12)))
    c = jnp.asarray(spd(rng, 2, 12))
    b = jnp.asarray(rng.normal(size=(2, 12, 1)))
    w = jnp.asarray(rng.normal(size=(2, 12, 1)))

    def solve(chol, tri):
        def f(s, b):
            factor = chol(s + jnp.swapaxes(s, -1, -2) + c)
            y = tri(factor, b, left_side=True, lower=True, transpose_a=False)
            x = tri(factor, y, left_side=True, lower=True, transpose_a=True)
            return jnp.sum(w * x) + jnp.sum(jnp.sin(factor))

        return f

    def lax_tri(c, b, **kw):
        return jax.lax.linalg.triangular_solve(c, b, **kw)

    def our_tri(c, b, **kw):
        return L.triangular_solve(c, b, conjugate_a=False, unit_diagonal=False, **kw)

    ours = jax.grad(solve(L.cholesky_lower, our_tri), argnums=(0, 1))(s, b)
    ref = jax.grad(solve(jax.lax.linalg.cholesky, lax_tri), argnums=(0, 1))(s, b)
    for g, r in zip(ours, ref, strict=True):
        assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-9, atol=1e-10)
    # entries are taken apart by splits, so reverse mode concatenates their cotangents; slicing
    # them one by one would give one pad of the whole matrix per entry, all summed
    grad_jaxpr = jax.make_jaxpr(jax.grad(solve(L.cholesky_lower, our_tri)))(s, b).jaxpr
    assert _targets(grad_jaxpr, ("pad",)) == 0
    assert _targets(grad_jaxpr, ("split",)) >= 12


@pytest.mark.parametrize("linalg", ["unrolled", "fused"])
def test_unrolled_rollout_matches_c_mujoco(arm, linalg):
    torques = np.random.default_rng(0).uniform(arm.ctrl_low, arm.ctrl_high, size=(3, arm.nu))
    traj = check_jit(lambda t: A.rollout_torques(arm, t, K, linalg=linalg))(
        jnp.asarray(torques * 0.8)
    )
    ref = c_reference(arm.mj_model, arm.joint_body_ids, torques * 0.8, K)
    assert_allclose(traj.qpos, ref["qpos"], atol=2e-4)
    assert_allclose(traj.qvel, ref["qvel"], atol=2e-3)
    assert_allclose(traj.actuator_force, ref["force"], rtol=1e-6, atol=1e-5)
    assert np.abs(ref["qpos"][-1]).max() > 0.1


def test_batch_last_rollouts_share_one_step_per_arm_and_float_width(monkeypatch):
    """Every fused_batch_last rollout of one arm reuses one physics step (so its traced jaxpr),
    kept per float width."""
    arm = A.load_arm("arm4")  # a fresh arm: an empty cache
    built = []
    make = A.rollout_step_fn
    monkeypatch.setattr(A, "rollout_step_fn", lambda *a, **k: built.append(a) or make(*a, **k))

    def batch(t):
        return jax.vmap(lambda u: A.rollout_torques(arm, u, 2, linalg="fused_batch_last"))(t)

    def qpos_dtype(batch_size, dtype):
        t = jax.ShapeDtypeStruct((batch_size, 2, arm.nu), dtype)
        return jax.eval_shape(batch, t).qpos.dtype

    width = jnp.asarray(0.0).dtype  # the float width in use (other tests here turn on x64)
    assert qpos_dtype(2, width) == width
    assert qpos_dtype(3, width) == width  # another program, the same step
    assert len(built) == 1
    with jax.enable_x64(not jax.config.jax_enable_x64):  # kept per float width
        other = jnp.asarray(0.0).dtype
        assert other != width and arm.rest_data().qpos.dtype == other
    assert arm.rest_data().qpos.dtype == width
