"""The house rules, checked on the source: layers that import only downwards, no import circle,
no module that takes another's private names, no function over 150 lines, no module over 800,
argparse only in the CLI, and nothing in the package that imports the research scripts of
``studies/`` (they import the package, not the other way). Each checker is also run on a small
tree with the fault it looks for, so that it can fail."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: package folder -> the module prefix it installs as
FOLDERS = {
    ROOT / "arnp_pyro": "arnp_pyro",
    ROOT / "models": "arnp_pyro.models",
    ROOT / "inference": "arnp_pyro.inference",
}

#: layer -> the layers it may import (itself included); bottom to top
#: ``arnp_pyro.tables`` (the one table writer, standard library only) may serve every layer
BASE = {"arnp_pyro.tables"}
LAYERS = {
    "arnp_pyro.tables": set(),
    "arnp_pyro.data": {"arnp_pyro.data"},
    "arnp_pyro.nn": {"arnp_pyro.nn"},
    "arnp_pyro.models": {"arnp_pyro.data", "arnp_pyro.nn", "arnp_pyro.models"},
    "arnp_pyro.plotting": {"arnp_pyro.data", "arnp_pyro.plotting"},
    "arnp_pyro.inference": {
        "arnp_pyro.data",
        "arnp_pyro.nn",
        "arnp_pyro.models",
        "arnp_pyro.plotting",
        "arnp_pyro.inference",
    },
    "arnp_pyro.experiments": {
        "arnp_pyro.data",
        "arnp_pyro.nn",
        "arnp_pyro.models",
        "arnp_pyro.plotting",
        "arnp_pyro.inference",
        "arnp_pyro.experiments",
    },
}
MAX_FUNCTION_LINES = 150
MAX_MODULE_LINES = 800


def modules(folders: dict) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under the folders."""
    out = {}
    for folder, prefix in folders.items():
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([prefix, *parts])
            if prefix == "arnp_pyro" and parts and parts[0] in ("models", "inference"):
                continue  # not part of this folder's package
            out[name] = path
    return out


def imports(name: str, path: Path) -> list[tuple[str, list[str]]]:
    """Every import of a module (top level and inside functions): (module, names)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((mod, [a.name for a in node.names]))
    return out


def layer_of(module: str) -> str | None:
    for layer in sorted(LAYERS, key=len, reverse=True):
        if module == layer or module.startswith(layer + "."):
            return layer
    return None


def layer_violations(mods: dict[str, Path]) -> list[str]:
    bad = []
    for name, path in mods.items():
        own = layer_of(name)
        if own is None:
            continue
        for mod, _ in imports(name, path):
            target = layer_of(mod)
            if target is not None and target not in LAYERS[own] | BASE and target != own:
                bad.append(f"{name} imports {mod} ({target} is not below {own})")
            if own != "arnp_pyro.cli" and mod == "argparse" and not name.endswith("__main__"):
                bad.append(f"{name} imports argparse (the CLI's)")
            if mod == "studies" or mod.startswith("studies."):
                bad.append(f"{name} imports {mod} (a research script, outside the package)")
            if own == "arnp_pyro.nn" and mod.split(".")[0] == "pyro":
                bad.append(f"{name} imports pyro (nn is plain torch)")
    return bad


def private_imports(mods: dict[str, Path]) -> list[str]:
    """Private names (``_x``, not ``__x__``) that one of the project's modules takes from
    another: a job from a job, a command from the options' module, a reader from a reader; or
    from a library (its private names are not its API: Pyro's ``_Subsample`` has the public
    ``pyro.poutine.util.site_is_subsample``)."""
    bad = []
    for name, path in mods.items():
        for mod, names in imports(name, path):
            if mod != name:
                bad += [f"{name} takes {mod}.{n}" for n in names
                        if n.startswith("_") and not n.endswith("__")]  # fmt: skip
    return bad


def import_cycles(mods: dict[str, Path]) -> list[list[str]]:
    """Circles in the graph of imports between the project's own modules."""
    graph = {}
    for name, path in mods.items():
        deps = set()
        for mod, names in imports(name, path):
            for cand in [f"{mod}.{n}" for n in names] + [mod]:
                if cand in mods and cand != name:
                    deps.add(cand)
                    break
        # a package's __init__ importing its own submodules is no circle of the layers
        graph[name] = {d for d in deps if not name.startswith(d + ".")}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return cycles


def long_functions(paths, limit=MAX_FUNCTION_LINES) -> list[str]:
    bad = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > limit:
                    where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
                    bad.append(f"{where}:{node.lineno} {node.name} ({n} lines)")
    return bad


def long_modules(paths, limit=MAX_MODULE_LINES) -> list[str]:
    bad = []
    for path in paths:
        n = len(path.read_text().splitlines())
        if n > limit:
            where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
            bad.append(f"{where} ({n} lines)")
    return bad


# --------------------------------------------------------------------------- the project


def test_layers_import_only_downwards():
    assert layer_violations(modules(FOLDERS)) == []


def test_no_import_circle():
    assert import_cycles(modules(FOLDERS)) == []


def test_modules_share_public_helpers_only():
    assert private_imports(modules(FOLDERS)) == []


def test_inference_holds_no_job_driver():
    names = {p.stem for p in (ROOT / "inference").glob("*.py")}
    assert not names & {"reproduce", "study", "cross_site", "sim2real", "gp_bench"}


def test_no_function_is_over_150_lines():
    paths = [p for folder in (*FOLDERS, ROOT / "bench") for p in folder.rglob("*.py")]
    assert long_functions(paths) == []


def test_no_module_is_over_800_lines():
    assert long_modules([p for folder in FOLDERS for p in folder.rglob("*.py")]) == []


def test_the_research_scripts_take_public_names_only():
    """``studies/`` imports the package's public names, as a user's script would."""
    mods = {f"studies.{p.stem}": p for p in sorted((ROOT / "studies").glob("*.py"))}
    assert mods, "studies/ holds the research scripts"
    assert private_imports(mods) == []


def test_readme_is_a_readme():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 300
    for page in ("docs/results.md", "docs/cli.md", "docs/data.md"):
        assert page in "\n".join(lines), f"the README links {page}"
        assert (ROOT / page).exists()


# --------------------------------------------------------------------------- the checkers fail


def _tree(tmp_path, files: dict) -> dict:
    folder = tmp_path / "arnp_pyro"
    for rel, text in files.items():
        p = folder / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return modules({folder: "arnp_pyro"})


def test_checkers_find_what_they_look_for(tmp_path):
    mods = _tree(
        tmp_path,
        {
            "__init__.py": "",
            "data/__init__.py": "",
            "data/tasks.py": "def f():\n    from arnp_pyro.nn.svi import g, _hidden\n"
            "from arnp_pyro import __version__\n",
            "nn/__init__.py": "",
            "nn/svi.py": "from arnp_pyro.data.tasks import f\nimport pyro\n",
            "data/predict.py": "from pyro.poutine.subsample_messenger import _Subsample\n",
            "experiments/__init__.py": "",
            "experiments/a.py": "from .b import _secret\n",
            "experiments/b.py": "from .a import x\n" + "def g():\n" + "    pass\n" * 151,
            "experiments/c.py": "import argparse\nfrom studies.x import y\n" + "x = 1\n" * 799,
        },
    )
    bad = layer_violations(mods)
    assert (
        "arnp_pyro.data.tasks imports arnp_pyro.nn.svi (arnp_pyro.nn is not below arnp_pyro.data)"
        in bad
    )
    assert "arnp_pyro.nn.svi imports pyro (nn is plain torch)" in bad
    assert ["arnp_pyro.experiments.a", "arnp_pyro.experiments.b"] in import_cycles(mods)
    assert ["arnp_pyro.data.tasks", "arnp_pyro.nn.svi"] in import_cycles(mods)
    assert private_imports(mods) == [
        "arnp_pyro.data.predict takes pyro.poutine.subsample_messenger._Subsample",
        "arnp_pyro.data.tasks takes arnp_pyro.nn.svi._hidden",
        "arnp_pyro.experiments.a takes arnp_pyro.experiments.b._secret",
    ]
    assert "arnp_pyro.experiments.c imports argparse (the CLI's)" in bad
    assert "arnp_pyro.experiments.c imports studies.x (a research script, outside the package)" in (
        bad
    )
    (long,) = long_functions(mods.values())
    assert long.startswith("b.py:2 g (152 lines)")
    assert long_modules(mods.values()) == ["c.py (801 lines)"]
