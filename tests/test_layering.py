"""The layering the folder tree shows: the library (everything in jaxsph/ outside apps/ and cli.py) imports
nothing from the applications or the command line, and the library's imports have no cycle."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "jaxsph"


def _module(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path):
    """Every jaxsph module a file imports, at any depth of the file."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("jaxsph"))
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxsph"):
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def _library():
    return {_module(p): p for p in PKG.rglob("*.py") if "apps" not in p.parts and p.name != "cli.py"}


def test_the_library_never_imports_the_applications_or_the_cli():
    bad = {name: sorted(i for i in _imports(p) if i.startswith(("jaxsph.apps", "jaxsph.cli")))
           for name, p in _library().items()}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, bad


def test_the_library_imports_have_no_cycle():
    lib = _library()
    graph = {name: {i for i in _imports(p) if i in lib and i != name} for name, p in lib.items()}
    # a package's __init__ re-exporting its submodules is not a cycle of the submodules
    for name in graph:
        graph[name] = {i for i in graph[name] if not name.startswith(i + ".")}
    state, stack = {}, []

    def visit(n):
        state[n] = "open"
        stack.append(n)
        for m in graph[n]:
            if state.get(m) == "open":
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(m):] + [m]))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = "done"

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_jaxsph_loads_three_jax_md_modules_and_a_later_import_jax_md_is_the_real_package():
    """``jaxsph._jax_md``: the CLI's import loads jax-md's partition, space and dataclasses without the package's
    ``__init__`` (no energy, rigid_body, nn modules); the user's later ``import jax_md`` is the whole package and
    shares those module objects."""
    import subprocess
    import sys
    code = ("import sys, jaxsph.cli\n"
            "loaded = sorted(k for k in sys.modules if k.startswith('jax_md'))\n"
            "import jax_md, jaxsph.neighbors\n"
            "print(loaded, jax_md.partition is jaxsph.neighbors.partition, hasattr(jax_md, 'energy'))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[0] == ("['jax_md.dataclasses', 'jax_md.partition', 'jax_md.space', 'jax_md.util'] "
                                        "True True"), out.stdout
