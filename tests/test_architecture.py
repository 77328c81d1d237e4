"""The dependency direction of DESIGN.md, checked on the source with ast."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "stream_cari"
PURE = ("fitting", "model", "warp")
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


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_layering(path):
    relative = path.relative_to(PACKAGE)
    imported = imports_of(path)
    if relative.parts[0] in PURE:
        assert imported <= ALLOWED_PURE, f"{relative} imports {imported - ALLOWED_PURE}"
    if "cv2" in imported:
        assert relative.parts[0] in ("vision", "io"), f"{relative} imports cv2"
    if "moderngl" in imported:
        assert relative.parts[0] == "render", f"{relative} imports moderngl"
    if "ctypes" in imported:
        assert relative.parts[0] == "render" or relative == Path("heap.py"), f"{relative} calls C directly"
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
