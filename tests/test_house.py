"""House rules of issue 23 that code review alone would let slip back: no import circle among
fnp's Python modules (module-level imports), and no function over 120 lines in the seeker's
Rust (`rust/seek/`) or in `python/fnp/train.py`."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import fnp

ROOT = Path(__file__).resolve().parents[1]
PKG = Path(fnp.__file__).resolve().parent  # the sources of the fnp under test (checkout or site-packages)
MAX_LINES = 120


def _module_name(p: Path) -> str:
    rel = p.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _top_level_imports(tree: ast.Module, name: str, is_pkg: bool, modules: set[str]) -> set[str]:
    """fnp modules imported at module level (not inside functions, not under TYPE_CHECKING)."""
    out: set[str] = set()
    pkg = name if is_pkg else name.rpartition(".")[0]

    def visit(stmts: list[ast.stmt]) -> None:
        for s in stmts:
            if isinstance(s, ast.If):
                test = ast.unparse(s.test)
                if "TYPE_CHECKING" not in test:
                    visit(s.body)
                visit(s.orelse)
            elif isinstance(s, ast.Try):
                visit(s.body)
            elif isinstance(s, ast.Import):
                out.update(a.name for a in s.names if a.name.startswith("fnp"))
            elif isinstance(s, ast.ImportFrom):
                base = s.module or ""
                if s.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - (s.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                if not base.startswith("fnp"):
                    continue
                for a in s.names:
                    sub = f"{base}.{a.name}"
                    out.add(sub if sub in modules else base)

    visit(tree.body)
    return out


def test_no_import_circle_among_fnp_modules() -> None:
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    modules = set(files)
    graph = {}
    for name, p in files.items():
        deps = _top_level_imports(ast.parse(p.read_text()), name, p.name == "__init__.py", modules)
        # a module importing its own package (or the top package, the aggregator) is not a circle
        graph[name] = {d for d in deps if d in modules and d != name and not name.startswith(d + ".")
                       and d != "fnp"}
    assert "fnp.selftrain" in graph["fnp.train"]  # the graph sees module-level imports
    cycles = _circles(graph)
    assert not cycles, f"import circles: {cycles[:5]}"


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every back edge of a depth-first search, as the circle it closes."""
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def dfs(u: str, path: list[str]) -> None:
        state[u] = 1
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                cycles.append(path[path.index(v):] + [v])
            elif v not in state:
                dfs(v, path + [v])
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            dfs(m, [m])
    return cycles


def test_no_circle_among_the_rust_modules() -> None:
    """The crate's top-level modules (`rust/<m>.rs`, `rust/<m>/`) use each other without a
    circle (`boxes` <-> `frustum` was one). Unit tests are left out."""
    rust = ROOT / "rust"
    tops = {p.stem for p in rust.glob("*.rs") if p.stem != "lib"}
    tops |= {p.name for p in rust.iterdir() if p.is_dir()}
    graph: dict[str, set[str]] = {t: set() for t in tops}
    for p in rust.rglob("*.rs"):
        top = p.relative_to(rust).parts[0].removesuffix(".rs")
        if top not in tops:
            continue
        body = p.read_text().split("#[cfg(test)]")[0]
        graph[top] |= {m for m in re.findall(r"crate::(\w+)", body) if m in tops and m != top}
    assert "boxes" in graph["seek"]  # the graph sees the uses
    cycles = _circles(graph)
    assert not cycles, f"module circles: {cycles[:5]}"


def _rust_functions(src: str) -> list[tuple[str, int, int]]:
    """(name, first line, line count) of every `fn` with a body, by brace matching."""
    lines = src.splitlines()
    out = []
    head = re.compile(r"^\s*(pub(\([^)]*\))?\s+)?(const\s+)?(unsafe\s+)?fn\s+(\w+)")
    for i, line in enumerate(lines):
        m = head.match(line)
        if not m:
            continue
        depth, opened = 0, False
        for j in range(i, len(lines)):
            code = lines[j].split("//")[0]
            if not opened and ";" in code and "{" not in code:
                break  # a declaration without a body
            depth += code.count("{") - code.count("}")
            opened |= "{" in code
            if opened and depth <= 0:
                out.append((m.group(5), i + 1, j - i + 1))
                break
    return out


def test_no_long_function_in_the_seeker_or_the_training_loop() -> None:
    long = []
    for p in sorted((ROOT / "rust" / "seek").glob("*.rs")):
        src = p.read_text()
        body = src.split("#[cfg(test)]")[0]  # unit tests may be long
        long += [f"{p.name}:{ln} {n} ({k} lines)" for n, ln, k in _rust_functions(body) if k > MAX_LINES]
    train = PKG / "train.py"
    for node in ast.walk(ast.parse(train.read_text())):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            k = (node.end_lineno or node.lineno) - node.lineno + 1
            if k > MAX_LINES:
                long.append(f"train.py:{node.lineno} {node.name} ({k} lines)")
    assert not long, long


def test_the_checks_see_what_they_check() -> None:
    """The parsers find a circle and a long function where there is one."""
    fns = _rust_functions("fn a() {\n" + "    x();\n" * 130 + "}\nfn b() { }\npub fn c(x: u8) -> u8;\n")
    assert [(n, k) for n, _, k in fns] == [("a", 132), ("b", 1)]
    t = ast.parse("import fnp.b\nfrom fnp import c\nif TYPE_CHECKING:\n    import fnp.d\n"
                  "def f():\n    import fnp.e\n")
    assert _top_level_imports(t, "fnp.a", False, {"fnp.b", "fnp.c", "fnp.d", "fnp.e"}) == {"fnp.b", "fnp.c"}
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert _circles({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []
