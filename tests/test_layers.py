"""The package's architecture, held by reading its imports: layers import downward only, no import cycle, the
applications on top (the library never imports them), ``__all__`` in every public module, and no module
importing another's private name. The layers are docs/architecture.md's."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "gpnoise"

#: Lowest first; a module may import from its own layer and the layers below it.
LAYERS = (
    ("foundation", ("gpnoise.errors", "gpnoise._constants", "gpnoise._compiled", "gpnoise._arrays", "gpnoise._io",
                    "gpnoise.budget", "gpnoise.dense", "gpnoise.series", "gpnoise.data")),
    ("state-space forms", ("gpnoise.statespace",)),
    ("kernels", ("gpnoise.kernels", "gpnoise.validation")),
    ("fitting families", ("gpnoise.families",)),
    ("models", ("gpnoise.system", "gpnoise.simulate")),
    ("filters", ("gpnoise.filters",)),
    ("fitting", ("gpnoise.fit", "gpnoise.pymc")),
    ("workflows", ("gpnoise.propagation", "gpnoise.online", "gpnoise.interop", "gpnoise.diagnostics",
                   "gpnoise.comparison", "gpnoise.batch", "gpnoise.population")),
    ("public namespace", ("gpnoise",)),
    ("applications", ("gpnoise.apps",)),
)  # fmt: skip


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def layer_of(module: str) -> int:
    """The index of the layer whose longest prefix names ``module`` (the bare package only by its own name)."""
    best, length = -1, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            matches = module == prefix or (prefix != "gpnoise" and module.startswith(prefix + "."))
            if matches and len(prefix) > length:
                best, length = index, len(prefix)
    return best


def imports_of(module: str) -> list[tuple[int, str, list[str]]]:
    """(line, imported module, names) of every gpnoise import in ``module``, in functions too."""
    found = []
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "gpnoise":
            submodules = [f"{node.module}.{alias.name}" for alias in node.names]
            if all(name in MODULES for name in submodules):  # from gpnoise import simulate: the module itself
                found += [(node.lineno, name, []) for name in submodules]
            else:
                found.append((node.lineno, node.module, [alias.name for alias in node.names]))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, alias.name, []) for alias in node.names if alias.name.split(".")[0] == "gpnoise"]
    return found


def test_every_module_has_a_layer():
    assert [module for module in MODULES if layer_of(module) < 0] == []


def test_layers_import_downward_only():
    upward = [
        f"{module}:{line} imports {target} ({LAYERS[layer_of(module)][0]} -> {LAYERS[layer_of(target)][0]})"
        for module in MODULES
        for line, target, _ in imports_of(module)
        if layer_of(target) > layer_of(module)
    ]
    assert upward == []


def test_the_library_never_imports_the_applications():
    library = [module for module in MODULES if not module.startswith("gpnoise.apps")]
    reaching = [f"{module}:{line}" for module in library for line, target, _ in imports_of(module)
                if target.startswith("gpnoise.apps")]  # fmt: skip
    assert reaching == []


def test_no_import_cycle():
    """Counting every import, module-level or inside a function: a cycle would mean two modules that need each
    other, which the layering's order must not hide."""
    graph = {module: {target for _, target, _ in imports_of(module) if target in MODULES} - {module}
             for module in MODULES}  # fmt: skip
    # a package's __init__ re-exports its modules: importing a package is not an edge back into it
    for module in graph:
        graph[module] = {target for target in graph[module] if not module.startswith(target + ".")}
    state, cycles = {}, []

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for target in sorted(graph[module]):
            if state.get(target) == "open":
                cycles.append(" -> ".join([*path[path.index(target) :], target]))
            elif target not in state:
                visit(target, [*path, target])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert cycles == []


def test_no_module_imports_another_modules_private_name():
    private = [f"{module}:{line} imports {target}.{name}" for module in MODULES
               for line, target, names in imports_of(module) for name in names
               if name.startswith("_") and not name.startswith("__")]  # fmt: skip
    assert private == []


@pytest.mark.parametrize("module", [m for m in MODULES if not any(part.startswith("_") for part in m.split("."))])
def test_every_public_module_declares_all(module):
    tree = ast.parse(MODULES[module].read_text())
    declared = [node for node in tree.body if isinstance(node, (ast.Assign, ast.AnnAssign))
                and any(getattr(target, "id", None) == "__all__"
                        for target in (node.targets if isinstance(node, ast.Assign) else [node.target]))]  # fmt: skip
    assert declared, f"{module} has no __all__"
    names = ast.literal_eval(declared[0].value)
    defined = {node.name for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))}
    defined |= {name.id for node in tree.body if isinstance(node, ast.Assign) for target in node.targets
                for name in ([target] if isinstance(target, ast.Name) else getattr(target, "elts", []))
                if isinstance(name, ast.Name)}  # fmt: skip
    defined |= {getattr(target, "id", None) for node in tree.body if isinstance(node, ast.AnnAssign)
                for target in [node.target]}  # fmt: skip
    defined |= {(alias.asname or alias.name).split(".")[0] for node in tree.body
                if isinstance(node, (ast.Import, ast.ImportFrom)) for alias in node.names}  # fmt: skip
    if "__getattr__" in defined:  # a package that loads its names on first use: each must load
        loaded = importlib.import_module(module)
        defined |= {name for name in names if getattr(loaded, name, None) is not None}
    assert sorted(set(names) - defined) == [], f"{module}.__all__ names what it does not define"


@pytest.mark.parametrize("modules", [["gpnoise"], ["gpnoise.apps.cli"], ["gpnoise.families.names"]])
def test_light_entry_points_import_neither_numba_nor_scipy(modules):
    # `import gpnoise` and `gpnoise --help` load numba (about 0.8 s), SciPy and PyMC only when a name needs them
    script = "import importlib, sys\n" + "".join(f"importlib.import_module({name!r})\n" for name in modules)
    script += "print(sorted({m.split('.')[0] for m in sys.modules} & {'numba', 'scipy', 'pymc', 'pandas', 'arviz'}))"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]", done.stdout


ENTRIES = {
    "fit_ml2": lambda gp, v, t, name: gp.fit_ml2(v, t, name),
    "fit_map": lambda gp, v, t, name: gp.fit_map(v, t, name),
    "fit_laplace": lambda gp, v, t, name: gp.fit_laplace(v, t, name, draws=20, chains=1, random_seed=0),
    "fit_posterior": lambda gp, v, t, name: gp.fit_posterior(v, t, name, draws=20, tune=20, chains=1, random_seed=0),
    "compare": lambda gp, v, t, name: gp.compare(v, t, [name, "white"]),
}


@pytest.mark.short_chains
@pytest.mark.parametrize("entry", sorted(ENTRIES))
@pytest.mark.parametrize("name", ["matern32+white", "scaled:sho+white", "icm:exponential+white"])
@pytest.mark.slow
def test_a_family_name_is_parsed_once_at_the_entry_point(monkeypatch, entry, name):
    """A kernel name is parsed where it enters (once per name), and a Family object is passed down from there: the
    string branch of :func:`gpnoise.families.registry.family` (which checks the prefixes first) runs once for the
    name itself and once for the base a scaled: or icm: family is built from (compare: once per name it ranks)."""
    import gpnoise
    from gpnoise.families import registry

    parsed = []
    check = registry._check_prefixes
    monkeypatch.setattr(
        registry, "_check_prefixes", lambda original, text: parsed.append(text) or check(original, text)
    )
    t = np.arange(80) * 0.25
    v = gpnoise.simulate.noise(gpnoise.kernels.Matern32(1.0, 1.0) + gpnoise.kernels.White(0.1), t, axes=2, rng=0)
    ENTRIES[entry](gpnoise, v, t, name)
    parts = {"scaled:sho+white": [name, "sho+white"], "icm:exponential+white": [name, "exponential+white"]}
    assert parsed == parts.get(name, [name]) + (["white"] if entry == "compare" else [])
