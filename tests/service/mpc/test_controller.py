from dataclasses import replace

import numpy as np
import pytest

from service.errors import InvalidInput
from service.geometry import Circle, Segment, signed_distance
from service.koopman.spec import MODEL_KINDS
from service.mpc.constraints import ObstacleField
from service.mpc.controller import TICK_FIELDS, near_wall_scale, solve_mpc, validate_request
from service.mpc.problem import NO_OBSTACLE_CLEARANCE, STATUSES, FootprintCircle, MPCRequest
from service.mpc.solvers import SOLVERS
from tests.service.mpc.models import fitted

WIDE = 1e3  # command box so wide that it never binds


@pytest.fixture(scope="module")
def koopman():
    return fitted("koopman")


def _world_centres(pred: np.ndarray, fp: tuple[FootprintCircle, ...]) -> np.ndarray:
    off = np.array([f.offset for f in fp])
    c, s = np.cos(pred[:, 2])[:, None], np.sin(pred[:, 2])[:, None]
    return pred[:, None, :2] + np.stack([c * off[:, 0] - s * off[:, 1],
                                         s * off[:, 0] + c * off[:, 1]], axis=-1)


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_unconstrained_qp_is_the_least_squares_solution(koopman, solver: str) -> None:
    H = 6
    state = np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.1, 0.3])
    req = MPCRequest(model=koopman, state=state, reference=np.array([[0.0, 0.0], [3.0, 1.0]]),
                     horizon=H, solver=solver, u_min=np.full(3, -WIDE), u_max=np.full(3, WIDE),
                     last_command=np.array([0.1, 0.0, -0.1]), weight_vel=0.5)
    res = solve_mpc(req)
    assert res.status == "optimal" and res.iterations == 1
    # closed form: X = c + G U (affine: read off from rollouts), then linear least squares
    x0 = np.zeros((1, 8))
    x0[0, 3:6] = state[3:6]
    x0[0, 6:] = np.sin(2 * np.pi * 0.3), np.cos(2 * np.pi * 0.3)
    roll = lambda U: koopman.rollout(x0, U.reshape(1, H, 3))[0, 1:, :6].reshape(-1)  # noqa: E731
    c = roll(np.zeros(3 * H))
    G = np.stack([roll(e) - c for e in np.eye(3 * H)], axis=1)
    ref = np.zeros((H, 6))
    ref[:, :3] = res.reference  # robot at the origin, heading 0: local = world
    ref_full = np.zeros((H, 6))
    ref_full[:, :3] = ref[:, :3]
    from service.mpc.reference import build_reference
    ref_full = build_reference(req.reference, np.zeros(2), 0.0, req.speed, koopman.dt, H)[1:]
    w = np.sqrt(np.tile([10.0, 10.0, 1.0, 0.5, 0.5, 0.5], H))
    D = np.eye(3 * H) - np.eye(3 * H, k=-3)
    e = np.zeros(3 * H)
    e[:3] = req.last_command
    lhs = np.vstack([w[:, None] * G, D])
    rhs = np.concatenate([w * (ref_full.reshape(-1) - c), e])
    U = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    np.testing.assert_allclose(res.commands.reshape(-1), U, atol=1e-5)


@pytest.mark.parametrize("solver", ["daqp", "osqp", "ipopt"])
def test_a_circle_in_the_way_is_avoided_with_bounds_kept(koopman, solver: str) -> None:
    fp = (FootprintCircle((0.15, 0.0), 0.2), FootprintCircle((-0.15, 0.0), 0.2))
    yaw = 0.6
    start = np.array([1.0, 2.0, yaw, 0.3, 0.0, 0.0, 0.1])
    goal = start[:2] + 3.0 * np.array([np.cos(yaw), np.sin(yaw)])
    obstacle = Circle(tuple(start[:2] + 0.9 * np.array([np.cos(yaw), np.sin(yaw)])), 0.3)
    req = MPCRequest(model=koopman, state=start, reference=np.vstack([start[:2], goal]),
                     obstacles=(obstacle,), footprint=fp, horizon=8, solver=solver,
                     last_command=np.array([0.3, 0.0, 0.0]), speed=0.6)
    res = solve_mpc(req)
    assert res.status == "optimal"
    assert res.commands.shape == (8, 3) and res.predicted.shape == (8, 3)
    assert np.all(res.commands >= req.u_min - 1e-9) and np.all(res.commands <= req.u_max + 1e-9)
    cen = _world_centres(res.predicted, fp)
    for i, f in enumerate(fp):
        assert np.all(signed_distance(obstacle, cen[:, i]) >= f.radius - 1e-3)
    assert res.min_clearance >= -1e-3 and res.violation <= 1e-3


def test_cbf_keeps_the_clearance(koopman) -> None:
    start = np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.1])
    obstacle = Circle((1.0, 0.0), 0.3)
    req = MPCRequest(model=koopman, state=start, reference=np.array([[0.0, 0.0], [3.0, 0.0]]),
                     obstacles=(obstacle,), horizon=8, cbf_gamma=0.5, margin=0.05)
    res = solve_mpc(req)
    assert res.status == "optimal"
    assert np.all(signed_distance(obstacle, res.predicted[:, :2]) >= 0.2 + 0.05 - 1e-3)


def test_osqp_and_ipopt_agree_on_a_convex_instance(koopman) -> None:
    state = np.array([0.5, -0.5, 0.3, 0.1, 0.0, 0.0, 0.7])
    req = MPCRequest(model=koopman, state=state, reference=np.array([[0.5, -0.5], [3.0, 2.0]]),
                     horizon=6, speed=0.8, u_max=np.array([0.5, 0.3, 0.8]))
    a = solve_mpc(req)
    b = solve_mpc(replace(req, solver="ipopt"))
    assert a.status == b.status == "optimal"
    assert np.any(np.isclose(a.commands[:, 0], 0.5))  # the bound binds
    np.testing.assert_allclose(a.commands, b.commands, atol=1e-3)
    np.testing.assert_allclose(a.predicted, b.predicted, atol=1e-3)


def test_daqp_and_osqp_agree_when_boxed_in_and_on_a_cbf_instance(koopman) -> None:
    # The API's default solver (DAQP) against OSQP where the slacks and the CBF rows act.
    d = 0.1
    walls = (Segment((-d, -d), (d, -d)), Segment((d, -d), (d, d)), Segment((d, d), (-d, d)),
             Segment((-d, d), (-d, -d)))
    boxed = MPCRequest(model=koopman, state=np.array([0, 0, 0, 0, 0, 0, 0.5]),
                       reference=np.array([[0.0, 0.0], [2.0, 0.0]]), obstacles=walls,
                       horizon=4)
    cbf = MPCRequest(model=koopman, state=np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.1]),
                     reference=np.array([[0.0, 0.0], [3.0, 0.0]]),
                     obstacles=(Circle((1.0, 0.0), 0.3),), horizon=8, cbf_gamma=0.5,
                     margin=0.05)
    for req in (boxed, cbf):
        a, b = solve_mpc(replace(req, solver="daqp")), solve_mpc(replace(req, solver="osqp"))
        assert a.status == b.status
        assert a.violation == pytest.approx(b.violation, abs=1e-4)
        assert a.min_clearance == pytest.approx(b.min_clearance, abs=1e-4)
        np.testing.assert_allclose(a.commands, b.commands, atol=1e-3)


@pytest.mark.parametrize("solver", ["daqp", "osqp", "ipopt"])
def test_boxed_in_is_relaxed_or_stopped_never_raised(koopman, solver: str) -> None:
    d = 0.1  # walls closer than the footprint radius (0.2)
    walls = (Segment((-d, -d), (d, -d)), Segment((d, -d), (d, d)), Segment((d, d), (-d, d)),
             Segment((-d, d), (-d, -d)))
    req = MPCRequest(model=koopman, state=np.array([0, 0, 0, 0, 0, 0, 0.5]),
                     reference=np.array([[0.0, 0.0], [2.0, 0.0]]), obstacles=walls, horizon=4,
                     solver=solver)
    res = solve_mpc(req)
    assert res.status in ("relaxed", "infeasible")
    assert res.violation > 0 and res.min_clearance < 0
    if res.status == "infeasible":
        assert np.all(res.commands == 0)


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_every_model_kind_gives_a_plan(kind: str) -> None:
    model = fitted(kind)
    solver = "ipopt" if kind == "mlp" else "osqp"
    req = MPCRequest(model=model, state=np.array([1.0, 1.0, 0.2, 0.2, 0.0, 0.0, 0.3]),
                     reference=np.array([[1.0, 1.0], [3.0, 1.5]]),
                     obstacles=(Circle((2.0, 0.4), 0.3),), horizon=4, solver=solver)
    res = solve_mpc(req)
    assert res.status in STATUSES and res.iterations >= 1
    assert res.commands.shape == (4, 3) and np.all(np.isfinite(res.predicted))
    assert np.all(res.commands >= req.u_min - 1e-9) and np.all(res.commands <= req.u_max + 1e-9)
    if res.status == "optimal":
        assert res.min_clearance >= -1e-3


def test_mlp_needs_ipopt() -> None:
    req = MPCRequest(model=fitted("mlp"), state=np.zeros(7) + 0.1,
                     reference=np.array([[1.0, 0.0]]))
    with pytest.raises(InvalidInput) as e:
        solve_mpc(req)
    assert e.value.field == "solver" and "ipopt" in e.value.message


def test_a_warm_start_from_an_answer_only_refines_it() -> None:
    """Re-solved from its own answer, the plan stays optimal and its cost cannot rise (the
    answer is consistent, so it competes as the initial guess). The iteration count is no
    property: the loop stops at the first consistent iterate, not at the optimum, so a warm
    start from a consistent but costly answer iterates on (here the cost falls about 8x, in 4
    iterations against the cold solve's 2, with the trust region)."""
    model = fitted("se2_koopman")
    req = MPCRequest(model=model, state=np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.2]),
                     reference=np.array([[0.0, 0.0], [2.0, 1.0]]),
                     obstacles=(Circle((0.8, 0.2), 0.25),), horizon=8, max_iterations=10)
    cold = solve_mpc(req)
    warm = solve_mpc(replace(req, warm_start=cold.commands))
    assert warm.status == cold.status == "optimal"
    assert warm.cost <= cold.cost + 1e-6
    assert warm.violation <= req.tolerance


def test_no_obstacles_reports_the_documented_clearance(koopman) -> None:
    res = solve_mpc(MPCRequest(model=koopman, state=np.zeros(7),
                               reference=np.array([[1.0, 0.0]])))
    assert res.min_clearance == NO_OBSTACLE_CLEARANCE and res.violation == 0.0


def test_a_spent_time_budget_still_answers(koopman) -> None:
    req = MPCRequest(model=koopman, state=np.zeros(7), reference=np.array([[1.0, 0.0]]),
                     obstacles=(Circle((0.5, 0.0), 0.1),), time_budget_s=1e-9)
    res = solve_mpc(req)
    assert res.status in STATUSES and "time budget" in res.message


@pytest.mark.parametrize(("change", "field"), [
    ({"horizon": 0}, "horizon"),
    ({"state": np.array([0, 0, 0, 0, 0, 0, np.nan])}, "state.phase"),
    ({"reference": np.zeros((0, 2))}, "reference"),
    ({"cbf_gamma": 1.0}, "cbf_gamma"),
    ({"solver": "gurobi"}, "solver"),
    ({"footprint": (FootprintCircle((0.0, 0.0), 0.0),)}, "footprint[0].radius"),
    ({"obstacles": (Circle((0.0, 0.0), -1.0),)}, "obstacles[0].radius"),
    ({"u_min": np.array([0.1, -0.3, -0.8])}, "u_min"),
    ({"warm_start": np.full((4, 2), 0.0)}, "warm_start"),
    ({"slow_distance": -0.1}, "slow_distance"),
    ({"slow_floor": (0.0, 0.4, 0.4)}, "slow_floor"),
    ({"slow_floor": (0.4, 1.5, 0.4)}, "slow_floor"),
    ({"slow_floor": (0.4, 0.4)}, "slow_floor"),
])
def test_bad_requests_name_the_field(koopman, change: dict, field: str) -> None:
    base = MPCRequest(model=koopman, state=np.zeros(7), reference=np.array([[1.0, 0.0]]))
    with pytest.raises(InvalidInput) as e:
        solve_mpc(replace(base, **change))
    assert e.value.field == field


@pytest.mark.parametrize(("change", "field"), [
    ({"state": np.array([0, 0, np.inf, 0, 0, 0, 0.0])}, "state"),
    ({"state": np.array([0, 0, 0, 0, 0, 0, np.nan])}, "state.phase"),
    ({"reference": np.zeros((0, 2))}, "reference"),
    ({"last_command": np.array([0.0, np.nan, 0.0])}, "last_command"),
    ({"warm_start": np.full((4, 2), 0.0)}, "warm_start"),
])
def test_tick_fields_are_checked_when_the_constants_were(koopman, change: dict,
                                                         field: str) -> None:
    """A session's later ticks (constants_checked) still have their own fields checked."""
    base = MPCRequest(model=koopman, state=np.zeros(7), reference=np.array([[1.0, 0.0]]))
    assert set(change) <= set(TICK_FIELDS)
    with pytest.raises(InvalidInput) as e:
        solve_mpc(replace(base, **change), constants_checked=True)
    assert e.value.field == field


def test_constants_checked_skips_the_constant_fields_only(koopman) -> None:
    """What ``constants_checked`` skips is exactly the checks of the non-tick fields: a bad
    constant passes unseen (the caller vouched for it), and the tick checks alone name the
    same first bad tick field as the full validation does."""
    base = MPCRequest(model=koopman, state=np.zeros(7), reference=np.array([[1.0, 0.0]]))
    bad_constant = replace(base, weight_pos=-1.0)
    with pytest.raises(InvalidInput, match="weight_pos"):
        validate_request(bad_constant)
    validate_request(bad_constant, constants_checked=True)
    good = solve_mpc(base)
    again = solve_mpc(base, constants_checked=True)
    np.testing.assert_array_equal(good.commands, again.commands)


@pytest.mark.parametrize("kind", ["koopman", "se2_koopman"])
def test_sub_knots_refuse_walking_through_a_thin_wall(kind: str) -> None:
    """A 4 cm wall 0.45 m ahead, a 5 cm circle at 0.6 m/s: the knots (dt = 0.5 s, about 0.35 m
    apart) straddle the wall, so the paper's constraint (substeps 0) accepts a plan whose
    segment 0 -> 1 goes through it; with 3 sub-knots per segment the through-plan is refused
    (the robot cannot stop in time: a relaxed answer whose violation is what the sub-knots
    miss) and the planned chord's points keep further out of the wall."""
    from service.geometry import Box
    from service.mpc.constraints import interpolate_knots

    wall = Box((0.45, 0.0), (0.04, 0.3), 0.0)
    fp = (FootprintCircle((0.0, 0.0), 0.05),)
    out = {}
    for S in (0, 3):
        req = MPCRequest(model=fitted(kind), state=np.array([0, 0, 0, 0.6, 0, 0, 0.0]),
                         reference=np.array([[0.0, 0.0], [3.0, 0.0]]), obstacles=(wall,),
                         footprint=fp, horizon=6, speed=0.8,
                         last_command=np.array([0.6, 0.0, 0.0]), substeps=S)
        res = solve_mpc(req)
        path = np.vstack([np.zeros((1, 2)), res.predicted[:, :2]])  # from the current pose
        sub = signed_distance(wall, interpolate_knots(path, S))
        fine = signed_distance(wall, interpolate_knots(path, 50))
        # what the answer reports is what its own constraint points see
        assert res.violation == pytest.approx(max(0.0, 0.05 - float(sub.min())), abs=1e-6)
        out[S] = (res, float(fine.min()),
                  float(signed_distance(wall, interpolate_knots(path, 3)).min()))
    (r0, fine0, pts0), (r3, _, pts3) = out[0], out[3]
    assert r0.status == "optimal" and r0.violation <= 1e-3
    assert fine0 < 0.0  # the accepted plan walks through the wall between two knots
    assert r3.status == "relaxed" and r3.violation > 1e-3  # refused as planned
    assert pts3 > pts0 + 0.01  # and pushed out at the same fractions of the segments


def test_a_feasible_initial_guess_is_never_replaced_by_a_worse_iterate(koopman) -> None:
    """run_iterations with a stand-in step: a step that drives into the wall ahead (full
    speed; its rollout misses the margin) does not replace the initial guess (the last command
    held: standing, which keeps it), so the answer stays optimal and says so; a step whose
    rollout keeps the constraints wins over the initial guess."""
    import time

    from service.geometry import Box
    from service.mpc.controller import _result, _true_prediction, build_context, run_iterations
    from service.mpc.loop import StepOutcome

    H = 6
    req = MPCRequest(model=koopman, state=np.array([0, 0, 0, 0, 0, 0, 0.0]),
                     reference=np.array([[0.0, 0.0], [3.0, 0.0]]),
                     obstacles=(Box((0.9, 0.0), (0.1, 1.0), 0.0),),
                     footprint=(FootprintCircle((0.0, 0.0), 0.2),), horizon=H, margin=0.05,
                     last_command=np.zeros(3))

    def step_to(U: np.ndarray):
        return lambda *_: StepOutcome(True, "optimal", U.copy())

    ctx = build_context(req, time.perf_counter())
    into_the_wall = np.tile([0.8, 0.0, 0.0], H)
    best, _, message, _ = run_iterations(ctx, step_to(into_the_wall))
    assert best is not None and best.violation == 0.0
    np.testing.assert_array_equal(best.U, np.zeros(3 * H))
    res = _result(ctx, best, 1, message, False)
    assert res.status == "optimal" and "the initial guess did: kept it" in res.message
    # what the step alone would have answered: deep into the margin and the wall
    X = _true_prediction(ctx, into_the_wall)
    assert ctx.field.violation(ctx.field.near(ctx.field.centres(X))) > 0.1

    ctx = build_context(req, time.perf_counter())
    back_off = np.tile([-0.1, 0.0, 0.0], H)
    best, _, message, _ = run_iterations(ctx, step_to(back_off))
    assert best is not None and best.violation == 0.0 and "initial guess" not in message
    np.testing.assert_array_equal(best.U, back_off)


def test_the_trust_region_bounds_each_step_of_the_nonlinear_kinds() -> None:
    """One SQP iteration from standing with a goal 3 m ahead: se2_koopman's first QP commands
    stay within the trust region of the last command held (zeros), the exact kind ignores
    it, and a bad trust region names its field."""
    tr = (0.1, 0.05, 0.2)
    for kind, bounded in (("se2_koopman", True), ("koopman", False)):
        req = MPCRequest(model=fitted(kind), state=np.array([0, 0, 0, 0, 0, 0, 0.0]),
                         reference=np.array([[0.0, 0.0], [3.0, 0.5]]), horizon=6, speed=0.8,
                         max_iterations=1, trust_region=tr)
        res = solve_mpc(req)
        step = np.max(np.abs(res.commands), axis=0)
        if bounded:
            assert np.all(step <= np.asarray(tr) + 1e-9), step
            free = solve_mpc(replace(req, trust_region=None))
            assert np.max(np.abs(free.commands[:, 0])) > tr[0] + 0.1  # it would go further
        else:
            assert step[0] > tr[0] + 0.1, step
    with pytest.raises(InvalidInput) as err:
        solve_mpc(replace(req, trust_region=(0.1, 0.0, 0.1)))
    assert err.value.field == "trust_region"


@pytest.mark.parametrize(("gap", "scale"), [(0.35, (1.0, 1.0, 1.0)), (0.25, (0.6, 0.5, 0.5)),
                                           (0.21, (0.6, 0.4, 0.4)), (0.1, (0.6, 0.4, 0.4))])
def test_the_command_box_shrinks_near_the_walls(koopman, gap: float,
                                                scale: tuple[float, float, float]) -> None:
    """A wall (segment y = gap) beside a 0.2 m circle at margin 0: clearance gap - 0.2; with
    slow_distance 0.1 and slow_floor (0.6, 0.4, 0.4) the box is scaled by max(floor,
    (gap - 0.2) / 0.1) per command, capped at 1, and a goal far ahead along the wall is chased
    at the scaled forward bound."""
    fp = (FootprintCircle((0.0, 0.0), 0.2),)
    wall = Segment((-5.0, gap), (20.0, gap))
    req = MPCRequest(model=koopman, state=np.array([0, 0, 0, 0, 0, 0, 0.0]),
                     reference=np.array([[0.0, 0.0], [20.0, 0.0]]), obstacles=(wall,),
                     footprint=fp, horizon=6, speed=2.0, slow_distance=0.1,
                     slow_floor=(0.6, 0.4, 0.4))
    fld = ObstacleField((wall,), fp, 0.0, 1.0, 0.0, np.zeros(3))
    assert fld.clearance_now() == pytest.approx(gap - 0.2)
    assert np.broadcast_to(near_wall_scale(req, fld), 3) == pytest.approx(scale)
    res = solve_mpc(req)
    assert res.status in ("optimal", "relaxed")
    top, low = np.max(res.commands, axis=0), np.min(res.commands, axis=0)
    assert np.all(top <= np.asarray(scale) * req.u_max + 1e-9), top
    assert np.all(low >= np.asarray(scale) * req.u_min - 1e-9), low
    assert top[0] == pytest.approx(scale[0] * req.u_max[0], abs=1e-3)  # the bound binds
    off = solve_mpc(replace(req, slow_distance=0.0))  # off: the paper's box
    assert np.max(off.commands[:, 0]) == pytest.approx(req.u_max[0], abs=1e-3)


def test_no_obstacles_no_slowing(koopman) -> None:
    req = MPCRequest(model=koopman, state=np.zeros(7), reference=np.array([[20.0, 0.0]]),
                     speed=2.0, slow_distance=0.5)
    fld = ObstacleField((), req.footprint, 0.0, 1.0, 0.0, np.zeros(3))
    assert fld.clearance_now() == float("inf") and near_wall_scale(req, fld) == 1.0
    assert np.max(solve_mpc(req).commands[:, 0]) == pytest.approx(req.u_max[0], abs=1e-3)


def test_relaxed_answer_does_not_depend_on_how_a_wall_is_split() -> None:
    """A corridor 4 cm too narrow for the circle (walls at y = +-0.18, radius 0.2): the relaxed
    answer keeps the robot centred, 2 cm into each wall, also when the left wall is given as
    three identical obstacles (generated maps build walls from many boxes). The slack is the
    circle's worst miss per knot (one per knot and circle); with one per obstacle the left
    wall's miss counted three times and the answer hugged the left wall at the right wall's
    expense (4 cm into it)."""
    model = fitted("integrator")
    left, right = Segment((-1.0, 0.18), (3.0, 0.18)), Segment((-1.0, -0.18), (3.0, -0.18))
    base = MPCRequest(model=model, state=np.zeros(7), reference=np.array([[0.0, 0.0], [2.0, 0.0]]),
                      obstacles=(left, right), horizon=4, solver="daqp",
                      footprint=(FootprintCircle((0.0, 0.0), 0.2),))
    one = solve_mpc(base)
    three = solve_mpc(replace(base, obstacles=(left, left, left, right)))
    for res in (one, three):
        assert res.status == "relaxed"
        assert res.violation == pytest.approx(0.02, abs=2e-3)
        np.testing.assert_allclose(res.predicted[1:, 1], 0.0, atol=2e-3)
    np.testing.assert_allclose(three.commands, one.commands, atol=1e-6)
