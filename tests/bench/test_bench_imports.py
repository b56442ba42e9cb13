"""The benchmarks import the packages they measure; no runtime package imports the benchmarks."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

from progvlm.common.cli import BENCHES

REPO = Path(__file__).resolve().parents[2]


def _imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at any depth of the file (lazy imports too)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.add(node.args[0].value)
    return out


def test_no_runtime_module_imports_the_benchmarks() -> None:
    offenders = sorted(
        f"{path.relative_to(REPO)} imports {mod}"
        for folder in ("common", "edge", "cloud", "sim")
        for path in (REPO / folder).rglob("*.py")
        for mod in _imported_modules(path)
        if mod == "progvlm.bench" or mod.startswith("progvlm.bench.")
    )
    assert not offenders, offenders


def test_no_benchmark_is_left_in_a_runtime_package() -> None:
    left = sorted(str(p.relative_to(REPO)) for folder in ("common", "edge", "cloud", "sim")
                  for p in (REPO / folder).rglob("*bench*.py"))
    assert not left, left


def test_every_bench_verb_names_a_bench_module() -> None:
    """``progvlm bench <what>`` resolves into progvlm.bench (the CLI names them as strings, imported when run)."""
    for name, (target, _) in BENCHES.items():
        module, _, func = target.partition(":")
        assert module.startswith("progvlm.bench."), f"{name}: {target}"
        path = REPO / "bench" / (module.removeprefix("progvlm.bench.") + ".py")
        tree = ast.parse(path.read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == func for n in tree.body), f"{name}: no {func} in {path}"


def test_every_bench_verb_imports_and_shows_its_options() -> None:
    """Each verb's module imports with its role's libraries and parses ``--help`` (in a child process: the
    spatial bench sets thread-count variables when imported, which would leak into this session's children)."""
    code = textwrap.dedent("""
        import contextlib, io
        from progvlm.common.cli import BENCHES, main
        for name in sorted(BENCHES):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                try:
                    main(["bench", name, "--help"])
                except SystemExit as e:
                    assert e.code == 0, name
            assert f"progvlm bench {name}" in buf.getvalue(), (name, buf.getvalue())
            print(name)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == sorted(BENCHES)
