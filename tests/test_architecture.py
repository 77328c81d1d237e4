"""The dependency direction of DESIGN.md, checked on the source with ast.

Every top-level module or folder of the package stands on one floor. A module
imports from its own floor and from the floors listed under it in
``MAY_IMPORT``, never from a floor above or beside it: pure maths never sees
I/O, OpenCV, OpenGL or the pipeline; perception (``vision``), input/output
(``io``) and drawing (``render``) never see each other, and meet only in the
wiring; the command line is on top and nothing imports it. A module added
under an existing folder takes that folder's floor (unless ``MODULE_FLOORS``
places it apart); a new top-level module or folder has to be placed on a floor
here, or the test says so.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "stream_cari"

#: Floor → the top-level names (a module's stem or a folder) standing on it.
FLOORS = {
    # Data types, frozen configurations, the exception family, the limits of what a user gives.
    "base": {"__init__", "types", "config", "errors", "limits", "data"},
    # Helpers of the running process: per-stage timings, the C heap, threads.
    "runtime": {"timings", "heap", "threads"},
    # The face model, the fit, the warps and the skin colour: numpy and scipy only.
    "maths": {"model", "fitting", "warp", "texture"},
    # Finds and loads the model files, into the maths' own types.
    "assets": {"assets"},
    # Settings another thread may change while frames flow.
    "controls": {"controls"},
    # Perception (OpenCV's networks), input and output (files, cameras, the panel), drawing (OpenGL).
    "vision": {"vision"},
    "io": {"io"},
    "render": {"render"},
    # Where the stages are put together and driven.
    "wiring": {"stages", "pipeline", "render_stage", "loop", "job_driver", "jobs", "records", "live", "bench", "batch",
               "batch_segments", "batch_runner", "batch_engines"},
    # The console entry and its argument types.
    "entry": {"cli", "arguments", "__main__"},
}

#: Floor → the floors its modules may import from, besides its own.
MAY_IMPORT = {
    "base": set(),
    "runtime": {"base"},
    "maths": {"base"},
    "assets": {"base", "maths"},
    "controls": {"base", "maths"},
    "vision": {"base", "runtime", "maths", "assets"},
    "io": {"base", "runtime", "maths", "controls"},
    "render": {"base", "runtime", "maths"},
    "wiring": {"base", "runtime", "maths", "assets", "controls", "vision", "io", "render"},
    "entry": {"base", "runtime", "maths", "assets", "controls", "vision", "io", "render", "wiring"},
}

#: Modules that stand on another floor than their folder's, each with the reason.
MODULE_FLOORS = {
    # Runs the texture's two worker threads (a thread pool, lowered priority): not pure maths.
    "texture.keeper": "wiring",
}

ALLOWED_PURE = {"numpy", "scipy", "stream_cari", "__future__", "dataclasses", "json", "importlib", "typing",
                "collections", "math", "functools", "heapq"}


def imports_of(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


def modules():
    return sorted(PACKAGE.rglob("*.py"))


def module_name(path: Path) -> str:
    """``stream_cari/io/sinks.py`` → ``stream_cari.io.sinks``; a package's ``__init__`` is the package."""
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_modules() -> dict[str, Path]:
    return {module_name(path): path for path in modules()}


def imported_modules(path: Path, known: dict[str, Path]) -> list[tuple[str, int]]:
    """The package's own modules ``path`` imports, anywhere in it (inside functions too), with the line:
    ``from stream_cari.model import sparse`` names ``stream_cari.model.sparse``; relative imports resolved."""
    own = module_name(path)
    package = own if path.name == "__init__.py" else own.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names if alias.name.split(".")[0] == "stream_cari"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            if module.split(".")[0] != "stream_cari":
                continue
            for alias in node.names:
                submodule = f"{module}.{alias.name}"
                found.append((submodule if submodule in known else module, node.lineno))
    return found


def floor_of(name: str) -> str | None:
    """The floor of ``stream_cari.X…`` (the package itself is ``__init__``, on the base floor)."""
    relative = name.partition(".")[2]
    if relative in MODULE_FLOORS:
        return MODULE_FLOORS[relative]
    top = relative.split(".")[0] if relative else "__init__"
    return next((floor for floor, members in FLOORS.items() if top in members), None)


def test_the_floors_are_described_consistently():
    assert set(MAY_IMPORT) == set(FLOORS)
    known = package_modules()
    for module, floor in MODULE_FLOORS.items():
        assert f"stream_cari.{module}" in known, f"MODULE_FLOORS places {module}, which no longer exists"
        assert floor in FLOORS, f"MODULE_FLOORS places {module} on {floor}, which is no floor"
    members = [name for names in FLOORS.values() for name in names]
    assert len(members) == len(set(members)), "a name stands on two floors"
    # The floors form a strict order: none may import a floor that may import it.
    for floor, below in MAY_IMPORT.items():
        assert floor not in below
        for other in below:
            assert floor not in MAY_IMPORT[other], f"{floor} and {other} may import each other"
            assert MAY_IMPORT[other] <= below, f"{floor} may import {other} but not all that {other} stands on"


def test_every_top_level_module_stands_on_a_floor():
    placed = {name for names in FLOORS.values() for name in names}
    top_level = {path.stem for path in PACKAGE.glob("*.py")}
    top_level |= {path.name for path in PACKAGE.iterdir() if path.is_dir() and any(path.rglob("*.py"))}
    unplaced = sorted(top_level - placed)
    assert not unplaced, (f"stream_cari/{unplaced[0]} stands on no floor: add {unplaced[0]!r} to one of FLOORS in "
                          f"tests/test_architecture.py (unplaced: {unplaced})")


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_a_module_imports_only_its_own_floor_and_those_below(path):
    known = package_modules()
    floor = floor_of(module_name(path))
    if floor is None:
        pytest.skip("stands on no floor (test_every_top_level_module_stands_on_a_floor fails for it)")
    allowed = MAY_IMPORT[floor] | {floor}
    forbidden = [f"{path.relative_to(PACKAGE.parent)}:{line} ({floor}) imports {name} "
                 f"({floor_of(name) or 'no floor'})"
                 for name, line in imported_modules(path, known) if floor_of(name) not in allowed]
    assert not forbidden, "\n".join(forbidden) + f"\n{floor} may import only from {sorted(allowed)}"


def test_no_module_imports_one_that_imports_it_back():
    known = package_modules()
    graph = {name: sorted({imported for imported, _ in imported_modules(path, known)
                           if imported in known and imported != name})
             for name, path in known.items()}
    # Depth-first search; a module met again while still on the path closes a cycle.
    state: dict[str, str] = {}
    path: list[str] = []
    cycles = []

    def visit(name: str) -> None:
        state[name] = "open"
        path.append(name)
        for imported in graph[name]:
            if state.get(imported) == "open":
                cycles.append(path[path.index(imported):] + [imported])
            elif imported not in state:
                visit(imported)
        path.pop()
        state[name] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name)
    assert not cycles, "import cycles:\n" + "\n".join(" → ".join(cycle) for cycle in cycles)


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_layering(path):
    relative = path.relative_to(PACKAGE)
    imported = imports_of(path)
    if floor_of(module_name(path)) == "maths":
        assert imported <= ALLOWED_PURE, f"{relative} imports {imported - ALLOWED_PURE}"
    if "cv2" in imported:
        assert relative.parts[0] in ("vision", "io"), f"{relative} imports cv2"
    if "moderngl" in imported:
        assert relative.parts[0] == "render", f"{relative} imports moderngl"
    if "ctypes" in imported:
        # The GL calls, malloc_trim, and prctl (a batch's worker stops with the batch).
        assert relative.parts[0] == "render" or relative in (Path("heap.py"), Path("threads.py")), \
            f"{relative} calls C directly"
    if "av" in imported:
        assert relative.parts[0] == "io", f"{relative} imports av"


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_print_or_exit_outside_the_cli(path):
    if path.name in ("cli.py", "__main__.py"):
        return
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            assert node.func.id != "print", f"print() in {path.name}:{node.lineno}"
        if isinstance(node, ast.Attribute) and node.attr == "exit":
            pytest.fail(f"sys.exit in {path.name}:{node.lineno}")
