from dataclasses import replace

import numpy as np
import pytest

from service.geometry import Box, Circle, Segment
from service.mpc import controller, nlp
from service.mpc.controller import solve_mpc
from service.mpc.nlp import Shooting
from service.mpc.problem import MPCRequest
from tests.service.mpc.models import fitted


@pytest.mark.parametrize("kind", ["koopman", "se2_koopman", "integrator", "mlp"])
def test_casadi_dynamics_match_the_numpy_model(kind: str) -> None:
    model = fitted(kind)
    x0 = model.local_state(np.array([0, 0, 0, 0.2, -0.1, 0.3, 0.6]))
    U = np.random.default_rng(4).uniform(-0.5, 0.5, size=(5, 3))
    S = Shooting(model, x0).rollout(U)
    np.testing.assert_allclose(S[:, :6], model.rollout(x0[None], U[None])[0, 1:, :6], atol=1e-9)


def _fixed_problems(model):
    """Circles and yawed boxes near a path (exact circle rows and linearised box rows), a
    CBF case and a boxed-in (relaxed) case."""
    obs = (Circle((1.2, 0.35), 0.25), Box((2.2, -0.4), (0.5, 0.3), 0.4), Circle((3.0, 0.5), 0.3))
    base = MPCRequest(model=model, state=np.array([0.0, 0.0, 0.1, 0.3, 0.0, 0.0, 0.2]),
                      reference=np.array([[0.0, 0.0], [4.0, 0.2]]), obstacles=obs, horizon=6,
                      solver="ipopt", last_command=np.array([0.3, 0.0, 0.0]), speed=0.6)
    d = 0.1
    walls = (Segment((-d, -d), (d, -d)), Segment((d, -d), (d, d)), Segment((d, d), (-d, d)),
             Segment((-d, d), (-d, -d)))
    return [
        base,
        replace(base, state=np.array([0.8, 0.1, 0.0, 0.4, 0.05, 0.1, 0.5])),
        replace(base, cbf_gamma=0.5, margin=0.05, horizon=4),
        replace(base, obstacles=walls, state=np.array([0, 0, 0, 0, 0, 0, 0.5]), horizon=4),
    ]


@pytest.mark.parametrize("kind", ["koopman", "se2_koopman", "mlp"])
def test_cached_nlp_gives_the_solutions_of_the_nlp_built_per_call(kind: str, monkeypatch) -> None:
    # The parametric, cached NLP is the same problem as the one built from scratch: same status
    # and the same commands (to IPOPT's tolerance) on fixed problems, when it is built (the
    # second sighting of a structure) and when it comes from the cache.
    model = fitted(kind)
    problems = _fixed_problems(model)
    nlp.clear_cache()
    for r in problems:
        solve_mpc(r)  # first sighting: direct build, structure remembered
    cached = [solve_mpc(r) for r in problems]  # built for the cache now
    assert nlp._cache
    again = [solve_mpc(r) for r in problems]  # from the cache
    with monkeypatch.context() as m:
        m.setattr(controller, "nlp_step", nlp.nlp_step_rebuild)
        ref = [solve_mpc(r) for r in problems]
    for a, b, r in zip(cached, again, ref, strict=True):
        assert a.status == b.status == r.status
        np.testing.assert_allclose(a.commands, r.commands, atol=1e-6)
        np.testing.assert_allclose(b.commands, r.commands, atol=1e-6)
        assert a.violation == pytest.approx(r.violation, abs=1e-6)
    assert {r.status for r in ref} >= {"optimal", "relaxed"}


def test_nlp_cache_builds_once_per_structure_and_keeps_the_budget_below_the_remaining() -> None:
    model = fitted("koopman")
    req = _fixed_problems(model)[0]
    nlp.clear_cache()
    solve_mpc(req)
    assert not nlp._cache and nlp._seen  # a structure met once is not built for the cache
    solve_mpc(req)
    n = len(nlp._cache)
    assert n >= 1
    solve_mpc(req)
    solve_mpc(replace(req, state=req.state + np.array([0.0, 0.0, 0.0, 0.01, 0, 0, 0])))
    assert len(nlp._cache) == n  # same structures: no new build
    for remaining in (1e-4, 0.0123, 0.05, 1.0, 7.3):
        wall = nlp._wall_limit(remaining)
        assert wall is not None
        assert wall <= max(remaining, 1e-3) + 1e-12
        assert wall >= 2 ** -0.25 * max(remaining, 1e-3) - 1e-12
    assert nlp._wall_limit(None) is None
