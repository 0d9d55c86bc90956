"""The layers of koopnav, checked on its source (``ast``, nothing imported).

One import graph over ``service``, ``models_store`` and ``sim_client`` (module-level imports and
imports inside functions; ``if TYPE_CHECKING:`` blocks are annotations only and skipped):

* no import cycle, counting imports inside functions too (a cycle hidden behind a
  function-level import is still a cycle);
* imports inside functions are for optional third-party packages only;
* the math (``service.koopman``, ``service.mpc``, ``service.planning``, ``service.geometry``)
  never imports fastapi, pydantic, the API, the settings, the store, the jobs or the sessions;
  ``service.koopman`` does not import the MPC;
* the store never imports ``service``; ``sim_client`` never imports ``service``;
* the HTTP boundary: fastapi and pydantic only in ``service.api``, ``service.core`` and the app
  factory / CLI;
* in ``sim_client``: the relay depends on the loop, the client, the errors, the scenarios, the
  bag writer (``sim_client.bags``, a leaf), the collection's command schedules and log format
  (``sim_client.data.commands`` / ``.logformat``) and the robot constants only (never on the
  simulated robot, the simulator's collection or the experiments); the loop reaches neither
  mujoco nor torch; experiments do not import each other.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("service", "models_store", "sim_client")
OPTIONAL = {"mujoco", "torch", "matplotlib", "tqdm", "lcm", "motioncapture", "cyclonedds",
            "casadi", "uvicorn", "osqp", "daqp", "piqp", "clarabel", "redis", "rq"}
MATH = ("service.koopman", "service.mpc", "service.planning", "service.geometry")
#: where the HTTP boundary's libraries may be imported
HTTP_BOUNDARY = ("service.api", "service.core", "service.main", "service.cli",
                 "service.cluster.worker")
#: our modules that import cyclonedds (optional) at module level
NEEDS_CYCLONEDDS = {"sim_client.relay.unitree", "sim_client.relay.odom"}
SHARED_EXPERIMENT_MODULES = {"common", "paper", "plots", "rollouts"}


def _name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


MODULES = {_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def _targets(node: ast.Import | ast.ImportFrom, module: str) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        pkg = module if MODULES[module].name == "__init__.py" else module.rsplit(".", 1)[0]
        for _ in range(node.level - 1):
            pkg = pkg.rsplit(".", 1)[0]
        base = f"{pkg}.{base}" if base else pkg
    # ``from pkg import mod`` imports the module pkg.mod when there is one
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


@cache
def imports(module: str) -> tuple[frozenset[str], frozenset[str]]:
    """(module-level imports, imports inside functions) of one of our modules."""
    tree = ast.parse(MODULES[module].read_text())
    top: set[str] = set()
    inner: set[str] = set()

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue
            if isinstance(child, ast.Import | ast.ImportFrom):
                (inner if in_function else top).update(_targets(child, module))
            visit(child, in_function or isinstance(
                child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda))

    visit(tree, False)
    return frozenset(top), frozenset(inner)


def _ours(names: frozenset[str]) -> set[str]:
    """Our modules among ``names``, with the packages whose ``__init__`` they run."""
    out: set[str] = set()
    for n in names:
        if n in MODULES:
            parts = n.split(".")
            out.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return out & set(MODULES)


def reach(module: str) -> set[str]:
    """Every module ``module`` loads at import time (module-level imports, transitively)."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        todo += _ours(imports(m)[0])
    return seen


def _in(module: str, prefixes: tuple[str, ...] | str) -> bool:
    prefixes = (prefixes,) if isinstance(prefixes, str) else prefixes
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _all_imports(module: str) -> frozenset[str]:
    top, inner = imports(module)
    return top | inner


def test_the_module_graph_has_no_cycle() -> None:
    """Direct imports, function-level ones included (a lazy import does not break a cycle)."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(_all_imports(m) & set(MODULES)):
            if state.get(n) == 1:
                raise AssertionError(f"import cycle: {' -> '.join([*path, m, n])}")
            if state.get(n) is None:
                visit(n, [*path, m])
        state[m] = 2

    for m in sorted(MODULES):
        if m not in state:
            visit(m, [])


def test_the_math_imports_no_web_store_or_service_state() -> None:
    forbidden_ours = ("service.api", "service.core", "service.jobs", "service.sessions",
                      "service.main", "service.cli", "service.logs", "models_store")
    for m in [m for m in MODULES if _in(m, MATH)]:
        for n in _all_imports(m):
            assert n.split(".")[0] not in {"fastapi", "pydantic", "pydantic_settings",
                                           "starlette", "uvicorn"}, f"{m} imports {n}"
            assert not _in(n, forbidden_ours), f"{m} imports {n}"
        if _in(m, "service.koopman"):
            assert not any(_in(n, "service.mpc") for n in _all_imports(m)), m


def test_fastapi_and_pydantic_only_at_the_http_boundary() -> None:
    web = {"fastapi", "pydantic", "pydantic_settings", "starlette"}
    for m in MODULES:
        if _in(m, HTTP_BOUNDARY):
            continue
        bad = {n for n in _all_imports(m) if n.split(".")[0] in web}
        assert not bad, f"{m} imports {sorted(bad)} outside the HTTP boundary"


def test_the_store_and_the_sim_client_never_import_the_service() -> None:
    for m in [m for m in MODULES if _in(m, ("models_store", "sim_client"))]:
        bad = {n for n in _all_imports(m) if _in(n, "service")}
        assert not bad, f"{m} imports {sorted(bad)}"


def test_lazy_imports_only_for_optional_packages() -> None:
    for m in MODULES:
        for n in imports(m)[1]:
            ok = n.split(".")[0] in OPTIONAL or n in NEEDS_CYCLONEDDS
            assert ok, f"{m} imports {n} inside a function"


def test_the_relay_depends_on_the_loop_only() -> None:
    # sim_client.data.commands / .logformat: the collection strategies and log format that
    # ``relay collect`` shares with the simulator's collection (numpy and the constants only)
    allowed = {"sim_client", "sim_client.bags", "sim_client.client", "sim_client.errors",
               "sim_client.data", "sim_client.data.commands", "sim_client.data.logformat",
               "sim_client.g1",
               "sim_client.g1.constants", "sim_client.nav", "sim_client.nav.loop",
               "sim_client.nav.scenarios"}
    for m in [m for m in MODULES if m.startswith("sim_client.relay")]:
        bad = {n for n in reach(m) | _ours(imports(m)[1])
               if not n.startswith("sim_client.relay")} - allowed
        assert not bad, f"{m} reaches {sorted(bad)}"


def test_the_loop_reaches_neither_mujoco_nor_torch() -> None:
    for m in reach("sim_client.nav.loop"):
        top, inner = imports(m)
        heavy = {n.split(".")[0] for n in top | inner} & {"mujoco", "torch"}
        assert not heavy, f"sim_client.nav.loop reaches {m}, which imports {heavy}"


def test_experiments_do_not_import_each_other() -> None:
    prefix = "sim_client.experiments."
    experiments = {m for m in MODULES if m.startswith(prefix)
                   and m.removeprefix(prefix) not in SHARED_EXPERIMENT_MODULES}
    assert {"sim_client.experiments.predict", "sim_client.experiments.tracking"} <= experiments
    for m in experiments:
        top, inner = imports(m)
        others = (_ours(top | inner) & experiments) - {m}
        if m == prefix + "predict":
            others -= {prefix + "predict_report"}
        assert not others, f"{m} imports {sorted(others)}"
