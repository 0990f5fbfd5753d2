"""Check the import rules of animgan's source: imports flow one way through the layers, modules
form no import cycle, and no module imports another module's private name.

    python tools/check_layers.py [REPO]      # exit 1 and one line per problem, else exit 0

Layers, lowest first (a module may import its own layer and those below it, never above):

    core      records, the canonical skeleton, the adapter contract, file helpers
    formats   file formats as plain records (read/write), no adapter logic
    ops       motion maths, pure functions
    schemas   the shard and manifest contract
    adapters  one per format: file -> takes
    pipeline  the build, stages, ONNX runtimes
    model     training, generation, evaluation
    web       the viewer and study pages (Flask), the 3D player's clip payload
    cli       the `animgan` program and the top-level package (cli, data, __main__)

Every import counts, also one inside a function: a lazy import still ties the rooms together.
The packages and their folders are read from pyproject.toml's package-dir, as installed.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

import tomllib

LAYERS = ("core", "formats", "ops", "schemas", "adapters", "pipeline", "model", "web", "cli")
TOP = "animgan"


@dataclass(frozen=True)
class Import:
    source: str  # importing module
    target: str  # imported module
    name: str  # the imported name ("" for a whole module)
    line: int


def modules(repo: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every package in pyproject.toml's package-dir and the
    subpackages in its folder (pipeline/samples/x.py -> animgan.pipeline.samples.x)."""
    cfg = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]
    out = {}
    for pkg, folder in cfg["package-dir"].items():
        root = repo / folder
        for f in sorted(root.rglob("*.py")):
            parts = [pkg, *f.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = f
    return out


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS[:-1] else "cli"


def _resolve(module: str, level: int, target: str | None, is_pkg: bool) -> str:
    if not level:
        return target or ""
    base = module.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def imports(repo: Path) -> tuple[dict[str, Path], list[Import], list[str]]:
    """Every import between animgan modules, and each use of another module's private name
    through a module alias (`mod._name`)."""
    mods = modules(repo)
    found, private_uses = [], []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        aliases: dict[str, str] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == TOP:
                        found.append(Import(mod, a.name, "", node.lineno))
                        if a.asname:
                            aliases[a.asname] = a.name
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(mod, node.level, node.module, path.stem == "__init__")
                if target.split(".")[0] != TOP:
                    continue
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    if sub in mods:  # `from animgan.ops import rigmap`: a module
                        found.append(Import(mod, sub, "", node.lineno))
                        aliases[a.asname or a.name] = sub
                    else:
                        found.append(Import(mod, target, a.name, node.lineno))
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
                and aliases[node.value.id] != mod
            ):
                private_uses.append(
                    f"{mod}:{node.lineno}: uses {aliases[node.value.id]}.{node.attr}, a private name of another module"
                )
    return mods, found, private_uses


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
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
                out.append(sorted(comp))

    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def problems(repo: Path) -> list[str]:
    mods, found, out = imports(repo)
    edges: dict[str, set[str]] = {}
    for imp in found:
        if imp.target not in mods:
            continue
        rank_from, rank_to = LAYERS.index(layer(imp.source)), LAYERS.index(layer(imp.target))
        if rank_to > rank_from:
            out.append(
                f"{imp.source}:{imp.line}: imports {imp.target} ({layer(imp.source)} may not import "
                f"{layer(imp.target)}, a layer above it)"
            )
        if imp.name.startswith("_") and imp.target != imp.source:
            out.append(
                f"{imp.source}:{imp.line}: imports {imp.name} from {imp.target}, a private name of another module"
            )
        # a package's __init__ importing its own modules is how a package is assembled, not a cycle
        if not (imp.source == imp.target.rsplit(".", 1)[0] or imp.target == imp.source):
            edges.setdefault(imp.source, set()).add(imp.target)
    for comp in cycles(edges):
        out.append("import cycle: " + " <-> ".join(comp))
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    repo = Path(argv[0]) if argv else Path(__file__).resolve().parent.parent
    found = problems(repo)
    for p in found:
        print(p)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
